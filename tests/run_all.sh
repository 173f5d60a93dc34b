#!/usr/bin/env bash
# THE test command of canmass (README "Run the tests"; .ci/run calls exactly this).
#
# On a fresh Debian machine as root it installs what it needs (apt packages only when missing, a
# .venv with the package and its test extras), then runs: ruff, pytest natively on everything but
# the `vcan` tests, and the `vcan` tests on a real vcan0 via tests/with_vcan.py (natively when the
# kernel has vcan, else inside one QEMU guest boot). Exits non-zero when any part fails; "no tests
# collected" counts as a failure.
set -uo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.." || exit 2
ROOT=$PWD
START=$(date +%s)
VENV=${CANMASS_VENV:-$ROOT/.venv}
PY=$VENV/bin/python
VCAN_TIMEOUT=${VCAN_TIMEOUT:-900}
export PIP_DISABLE_PIP_VERSION_CHECK=1

say() { printf '\n=== %s (t+%ss)\n' "$*" "$(($(date +%s) - START))"; }
die() { printf 'run_all.sh: %s\n' "$*" >&2; exit 1; }

# --- 1. system packages (only the missing ones) ------------------------------------------------
say "system packages"
need=()
pkg_ok() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q 'install ok installed'; }
for p in qemu-system-x86 linux-image-amd64 busybox-static can-utils iproute2; do
    pkg_ok "$p" || need+=("$p")
done
command -v python3 >/dev/null || need+=(python3)
# Debian's python3 needs python3-venv for `python3 -m venv` (its ensurepip is split out)
[ -x "$PY" ] || pkg_ok python3-venv || { [ "$(command -v python3)" != /usr/bin/python3 ] \
    && python3 -c 'import ensurepip, venv' 2>/dev/null; } || need+=(python3-venv)
command -v systemd-analyze >/dev/null || need+=(systemd)
if [ ${#need[@]} -gt 0 ]; then
    echo "installing: ${need[*]}"
    SUDO=
    if [ "$(id -u)" != 0 ]; then
        command -v sudo >/dev/null || die "need root (or sudo) to apt-get install ${need[*]}"
        SUDO=sudo
    fi
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get update -qq || die "apt-get update failed"
    $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null \
        || die "apt-get install ${need[*]} failed"
else
    echo "all present"
fi

# --- 2. Python environment ---------------------------------------------------------------------
say "python environment ($VENV)"
if [ ! -x "$PY" ]; then
    python3 -m venv "$VENV" || die "python3 -m venv $VENV failed"
fi
"$PY" -m pip install -q -e "$ROOT[test]" || die "pip install -e '.[test]' failed"

failed=()

# --- 3. lint -----------------------------------------------------------------------------------
say "ruff"
lint_paths=(src tests)
[ -d benchmarks ] && lint_paths+=(benchmarks)
"$VENV/bin/ruff" check "${lint_paths[@]}" || failed+=("ruff check")
"$VENV/bin/ruff" format --check "${lint_paths[@]}" || failed+=("ruff format --check")

# pytest exit 5 = "no tests collected": a failure here, never a pass.
pytest_rc() {
    local rc=$1 what=$2
    if [ "$rc" = 5 ]; then
        echo "run_all.sh: $what collected no tests" >&2
        failed+=("$what (no tests)")
    elif [ "$rc" != 0 ]; then
        failed+=("$what (exit $rc)")
    fi
}

# Count test cases, failures, errors and skips in a JUnit XML file.
junit_count() {
    "$PY" - "$1" <<'EOF'
import sys
import xml.etree.ElementTree as ET

try:
    root = ET.parse(sys.argv[1]).getroot()
except (OSError, ET.ParseError) as exc:
    print(f"no report ({exc})")
    sys.exit(0)
cases = list(root.iter("testcase"))
fail = sum(1 for c in cases if c.find("failure") is not None or c.find("error") is not None)
skip = sum(1 for c in cases if c.find("skipped") is not None)
print(f"{len(cases)} run, {len(cases) - fail - skip} passed, {fail} failed, {skip} skipped")
EOF
}

REPORTS=$(mktemp -d "${TMPDIR:-/tmp}/canmass-tests.XXXXXX")
trap 'rm -rf "$REPORTS"' EXIT

# --- 4. native tests ---------------------------------------------------------------------------
# one pytest-xdist worker per CPU (PYTEST_WORKERS overrides; 0: no workers); worksteal keeps the
# few long end-to-end tests from queueing behind each other
say "pytest (native, not vcan; ${PYTEST_WORKERS:-auto} workers)"
"$PY" -m pytest -q -m "not vcan" -n "${PYTEST_WORKERS:-auto}" --dist worksteal \
    --junitxml="$REPORTS/native.xml" -p no:cacheprovider --basetemp="$REPORTS/native-tmp"
pytest_rc $? "native pytest"
NATIVE_COUNT=$(junit_count "$REPORTS/native.xml")

# --- 5. vcan tests, on a real vcan0 (one guest boot) --------------------------------------------
say "vcan test data (simulated drives and their replays, natively)"
# Python in the guest is ~20x slower: byte-compile and simulate here, the guest only reads.
"$PY" -m compileall -q src tests >/dev/null || true
if "$PY" tests/vcan/vcan_support.py prepare "$REPORTS/vcan-data"; then
    export CANMASS_VCAN_CACHE="$REPORTS/vcan-data"
else
    failed+=("vcan test data")
fi

say "pytest -m vcan tests/vcan (real vcan0 via tests/with_vcan.py)"
CANMASS_VCAN_REQUIRED=1 python3 "$ROOT/tests/with_vcan.py" --timeout "$VCAN_TIMEOUT" -- \
    "$PY" -m pytest -v -m vcan tests/vcan --junitxml="$REPORTS/vcan.xml" -p no:cacheprovider \
    -p no:hypothesispytest -rP \
    --basetemp="$REPORTS/vcan-tmp"
pytest_rc $? "vcan pytest"
VCAN_COUNT=$(junit_count "$REPORTS/vcan.xml")

# --- summary -----------------------------------------------------------------------------------
say "summary"
echo "native tests: $NATIVE_COUNT"
echo "vcan tests:   $VCAN_COUNT"
echo "total time:   $(($(date +%s) - START)) s"
if [ ${#failed[@]} -gt 0 ]; then
    printf 'FAILED: %s\n' "${failed[@]}"
    exit 1
fi
echo "ALL PASSED"
