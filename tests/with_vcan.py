#!/usr/bin/env python3
"""Run a command with a real SocketCAN ``vcan0``.

Natively when the running kernel can provide ``vcan0`` (it exists, or ``ip link add dev vcan0 type
vcan`` works); otherwise inside a throw-away QEMU guest (TCG) that boots the installed Debian
kernel with a tiny initramfs built here on the fly (busybox-static + the virtio/9p/CAN modules),
mounts the host's ``/`` over 9p, chroots into it, brings up ``lo`` and ``vcan0`` and runs the
command there with the same working directory and environment. The command's stdout/stderr are
streamed through and its exit status is returned.

Usage::

    python3 tests/with_vcan.py [--mode auto|native|qemu] [--timeout S] [--probe] -- CMD [ARG...]

Exit status: the command's own, or 124 when the timeout expired (QEMU is killed), or 125 when vcan0
cannot be provided (the reason is printed on stderr as one line starting with ``with_vcan:``).

Only the standard library is used, so it runs before any virtualenv exists.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import lzma
import os
import re
import shlex
import shutil
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXIT_TIMEOUT = 124
EXIT_NO_VCAN = 125
POWEROFF_GRACE_S = 3.0

#: Kernel modules the guest needs, in load order (dependencies first).
MODULES = (
    "virtio_ring",
    "virtio",
    "virtio_pci_legacy_dev",
    "virtio_pci_modern_dev",
    "virtio_pci",
    "netfs",
    "fscache",
    "9pnet",
    "9pnet_virtio",
    "9p",
    "can-dev",
    "vcan",
    "can",
    "can-raw",
    "can-bcm",
)
#: Modules that may be built into the kernel (or absent in some versions) without harm.
OPTIONAL_MODULES = frozenset({"virtio_pci_legacy_dev", "virtio_pci_modern_dev", "netfs", "fscache"})

#: Environment variables not passed into the guest (they describe the host session).
ENV_SKIP = frozenset({"PWD", "OLDPWD", "SHLVL", "_", "TERM", "COLUMNS", "LINES", "NOTIFY_SOCKET"})

BUSYBOX_CANDIDATES = ("/bin/busybox", "/usr/bin/busybox", "/usr/lib/initramfs-tools/bin/busybox")


class NoVcan(Exception):
    """vcan0 cannot be provided; the message says why."""


def log(msg: str) -> None:
    """Print one diagnostic line on stderr."""
    print(f"with_vcan: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- native


def vcan0_exists() -> bool:
    """True when the running kernel already has a vcan0 interface."""
    return Path("/sys/class/net/vcan0").exists()


def try_native_setup() -> tuple[bool, bool, str]:
    """Try to provide vcan0 on the host: (ok, created_here, reason_if_not)."""
    if vcan0_exists():
        up = subprocess.run(["ip", "link", "set", "up", "vcan0"], capture_output=True, text=True)
        if up.returncode != 0:
            return False, False, f"vcan0 exists but cannot be set up: {up.stderr.strip()}"
        return True, False, ""
    if shutil.which("ip") is None:
        return False, False, "no 'ip' command (install iproute2)"
    add = subprocess.run(
        ["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, text=True
    )
    if add.returncode != 0:
        return False, False, f"host kernel cannot create vcan0: {add.stderr.strip() or 'failed'}"
    up = subprocess.run(["ip", "link", "set", "up", "vcan0"], capture_output=True, text=True)
    if up.returncode != 0:
        subprocess.run(["ip", "link", "del", "vcan0"], capture_output=True)
        return False, False, f"created vcan0 but cannot set it up: {up.stderr.strip()}"
    return True, True, ""


def run_native(cmd: list[str], timeout: float | None, created: bool) -> int:
    """Run the command on the host (vcan0 is available)."""
    log("vcan0 available natively")
    proc = subprocess.Popen(cmd, start_new_session=True)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        log(f"timeout after {timeout:.0f} s: killing the command")
        kill_group(proc)
        return EXIT_TIMEOUT
    except KeyboardInterrupt:
        kill_group(proc)
        raise
    finally:
        if created:
            subprocess.run(["ip", "link", "del", "vcan0"], capture_output=True)


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL a process started with start_new_session=True and its whole group."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)


# --------------------------------------------------------------------------- guest pieces


def _version_key(kv: str) -> list[int]:
    return [int(x) for x in re.findall(r"\d+", kv)]


def find_kernel(kv: str | None) -> tuple[str, Path]:
    """The kernel version and image to boot: ``kv`` or the newest /boot/vmlinuz-* with modules."""
    if kv:
        image = Path(f"/boot/vmlinuz-{kv}")
        if not image.is_file():
            raise NoVcan(f"no kernel image {image} (install linux-image-amd64)")
        return kv, image
    found = []
    for image in Path("/boot").glob("vmlinuz-*"):
        version = image.name[len("vmlinuz-") :]
        if Path(f"/lib/modules/{version}").is_dir():
            found.append((version, image))
    if not found:
        raise NoVcan("no /boot/vmlinuz-* with matching /lib/modules (install linux-image-amd64)")
    found.sort(key=lambda vi: _version_key(vi[0]))
    return found[-1]


def module_file(kv: str, name: str) -> Path | None:
    """Path of module ``name`` for kernel ``kv`` (via modinfo, else a search), None if builtin."""
    if shutil.which("modinfo") or Path("/sbin/modinfo").exists():
        exe = shutil.which("modinfo") or "/sbin/modinfo"
        res = subprocess.run(
            [exe, "-k", kv, "-F", "filename", name], capture_output=True, text=True
        )
        out = res.stdout.strip().splitlines()
        if res.returncode == 0 and out:
            if out[0].startswith("(builtin)"):
                return None
            return Path(out[0])
    builtin = Path(f"/lib/modules/{kv}/modules.builtin")
    alt = {name, name.replace("-", "_"), name.replace("_", "-")}
    if builtin.is_file():
        for line in builtin.read_text().splitlines():
            stem = Path(line).name.split(".ko")[0]
            if stem in alt:
                return None
    for path in Path(f"/lib/modules/{kv}").rglob("*.ko*"):
        if path.name.split(".ko")[0] in alt:
            return path
    raise FileNotFoundError(name)


def read_module(path: Path) -> bytes:
    """The module's ELF bytes, decompressed from .ko.xz / .ko.zst / .ko.gz when needed."""
    data = path.read_bytes()
    if path.name.endswith(".xz"):
        return lzma.decompress(data)
    if path.name.endswith(".gz"):
        return gzip.decompress(data)
    if path.name.endswith(".zst"):
        zstd = shutil.which("zstd")
        if zstd is None:
            raise NoVcan(f"{path} is zstd-compressed and no 'zstd' command exists (install zstd)")
        return subprocess.run([zstd, "-dc", str(path)], capture_output=True, check=True).stdout
    return data


def is_static_elf(path: Path) -> bool:
    """True when the ELF file has no PT_INTERP program header (statically linked)."""
    with path.open("rb") as f:
        head = f.read(64)
        if head[:4] != b"\x7fELF" or head[4] != 2:
            return False
        (phoff,) = struct.unpack_from("<Q", head, 32)
        phentsize, phnum = struct.unpack_from("<HH", head, 54)
        f.seek(phoff)
        table = f.read(phentsize * phnum)
    return all(struct.unpack_from("<I", table, i * phentsize)[0] != 3 for i in range(phnum))


def find_busybox() -> Path:
    """A statically linked busybox (from busybox-static)."""
    for cand in BUSYBOX_CANDIDATES:
        p = Path(cand)
        if p.is_file() and is_static_elf(p):
            return p
    raise NoVcan("no statically linked busybox (install busybox-static)")


def cpio_newc(entries: list[tuple[str, int, bytes]]) -> bytes:
    """A cpio 'newc' archive of (name, mode, data) entries, with the trailer."""
    out = bytearray()
    ino = 1
    for name, mode, data in [*entries, ("TRAILER!!!", 0, b"")]:
        nameb = name.encode() + b"\0"
        fields = (ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(nameb), 0)
        out += b"070701" + b"".join(b"%08X" % v for v in fields)
        out += nameb
        out += b"\0" * (-len(out) % 4)
        out += data
        out += b"\0" * (-len(out) % 4)
        ino += 1
    return bytes(out)


INIT_SCRIPT = r"""#!/bin/busybox sh
B=/bin/busybox
$B mkdir -p /proc /sys /dev /mnt
$B mount -t proc proc /proc
$B mount -t sysfs sysfs /sys
$B mount -t devtmpfs devtmpfs /dev
say() { echo "with_vcan-guest: $*" > /dev/console; }
off() { $B sync; echo o > /proc/sysrq-trigger; $B poweroff -f; $B sleep 10; }
job=""
for w in $($B cat /proc/cmdline); do
  case "$w" in withvcan.job=*) job="${w#withvcan.job=}";; esac
done
for m in __MODULES__; do
  [ -f /lib/mod/$m.ko ] && { $B insmod /lib/mod/$m.ko || say "insmod $m failed"; }
done
if ! $B mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000__CACHE__ hostroot /mnt; then
  say "cannot mount the host root over 9p"; off
fi
# Fresh guest instances over the host's /proc, /sys, /dev (never the host's, seen through 9p).
$B mount -t proc proc /mnt/proc || { say "cannot mount /proc"; off; }
$B mount -t sysfs sysfs /mnt/sys || { say "cannot mount /sys"; off; }
$B mount -t devtmpfs devtmpfs /mnt/dev || { say "cannot mount /dev"; off; }
if [ "$($B stat -f -c %T /mnt/proc)" != proc ] || [ ! -e /mnt/proc/self/stat ]; then
  say "/proc in the chroot is not the guest's procfs"; off
fi
$B mount -t tmpfs tmpfs /mnt/run || say "cannot mount /run"
$B mkdir -p /mnt/dev/shm /mnt/dev/pts
$B mount -t tmpfs tmpfs /mnt/dev/shm || say "cannot mount /dev/shm"
$B mount -t devpts devpts /mnt/dev/pts || say "cannot mount /dev/pts"
$B chroot /mnt /bin/sh "$job" || say "job script failed to start"
off
"""

GUEST_JOB = r"""#!/bin/sh
# Runs inside the guest, chrooted into the host's /.
J=__JOBDIR__
fail() { echo "$*" > "$J/setup_error"; echo 125 > "$J/rc"; sync; exit 0; }
ip link set lo up || fail "cannot bring up lo in the guest"
ip link add dev vcan0 type vcan || fail "guest kernel cannot create vcan0"
ip link set up vcan0 || fail "cannot set vcan0 up in the guest"
hostname vcan-guest 2>/dev/null || true
. "$J/env.sh"
# Temporary files on the guest's own tmpfs: QEMU's 9p cannot truncate or stat a file that was
# unlinked while open (tempfile.TemporaryFile, pytest's capture), which fails with ENOENT.
export WITH_VCAN_HOST_TMPDIR="${TMPDIR:-/tmp}"
mkdir -p /run/with_vcan-tmp && export TMPDIR=/run/with_vcan-tmp
cd __CWD__ || fail "cannot cd to __CWD__ in the guest"
touch "$J/started"
__CMD__ > "$J/stdout" 2> "$J/stderr" < /dev/null
echo $? > "$J/rc.tmp"
sync
mv "$J/rc.tmp" "$J/rc"
sync
"""


def build_initramfs(kv: str, out: Path, cache: str) -> None:
    """Write the tiny gzip'ed initramfs for kernel ``kv`` to ``out``."""
    busybox = find_busybox()
    entries: list[tuple[str, int, bytes]] = [
        ("bin", stat.S_IFDIR | 0o755, b""),
        ("lib", stat.S_IFDIR | 0o755, b""),
        ("lib/mod", stat.S_IFDIR | 0o755, b""),
        ("bin/busybox", stat.S_IFREG | 0o755, busybox.read_bytes()),
    ]
    names = []
    for name in MODULES:
        try:
            path = module_file(kv, name)
        except FileNotFoundError:
            if name in OPTIONAL_MODULES:
                continue
            raise NoVcan(
                f"kernel {kv} has no module {name} (is linux-image-{kv} complete?)"
            ) from None
        if path is None:
            continue  # built in
        entries.append((f"lib/mod/{name}.ko", stat.S_IFREG | 0o644, read_module(path)))
        names.append(name)
    cache_opt = f",cache={cache}" if cache != "none" else ""
    init = INIT_SCRIPT.replace("__MODULES__", " ".join(names)).replace("__CACHE__", cache_opt)
    entries.append(("init", stat.S_IFREG | 0o755, init.encode()))
    out.write_bytes(gzip.compress(cpio_newc(entries), compresslevel=1))


def write_job(jobdir: Path, cmd: list[str], cwd: str) -> Path:
    """Write the guest's job script and environment file into ``jobdir``."""
    env_lines = []
    for key, value in sorted(os.environ.items()):
        if key in ENV_SKIP or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            continue
        env_lines.append(f"export {key}={shlex.quote(value)}")
    env_lines.append("export WITH_VCAN_GUEST=1")
    (jobdir / "env.sh").write_text("\n".join(env_lines) + "\n")
    script = (
        GUEST_JOB.replace("__JOBDIR__", shlex.quote(str(jobdir)))
        .replace("__CWD__", shlex.quote(cwd))
        .replace("__CMD__", shlex.join(cmd))
    )
    path = jobdir / "guest.sh"
    path.write_text(script)
    return path


class Tail:
    """Copy what a file gains to a binary stream."""

    def __init__(self, path: Path, stream) -> None:
        self.path, self.stream, self.pos = path, stream, 0

    def pump(self) -> None:
        try:
            with self.path.open("rb") as f:
                f.seek(self.pos)
                data = f.read()
        except FileNotFoundError:
            return
        if data:
            self.pos += len(data)
            self.stream.write(data)
            self.stream.flush()


def qemu_command(
    kv_image: Path, initrd: Path, job: Path, console: Path, mem: int, smp: int, cpu: str
) -> list[str]:
    """The qemu-system-x86_64 argument vector."""
    return [
        "qemu-system-x86_64",
        "-accel",
        "tcg,thread=multi",
        "-cpu",
        cpu,
        "-m",
        str(mem),
        "-smp",
        str(smp),
        "-nographic",
        "-no-reboot",
        "-nic",
        "none",
        "-serial",
        f"file:{console}",
        "-monitor",
        "none",
        "-kernel",
        str(kv_image),
        "-initrd",
        str(initrd),
        "-append",
        f"console=ttyS0 quiet panic=-1 withvcan.job={job}",
        "-virtfs",
        "local,path=/,mount_tag=hostroot,security_model=passthrough,multidevs=remap,id=r0",
    ]


def run_qemu(cmd: list[str], args: argparse.Namespace) -> int:
    """Run the command inside a QEMU guest that has vcan0."""
    if shutil.which("qemu-system-x86_64") is None:
        raise NoVcan("no qemu-system-x86_64 (install qemu-system-x86)")
    kv, image = find_kernel(args.kernel)
    if not os.access(image, os.R_OK):
        raise NoVcan(f"cannot read {image} (run as root)")
    keep = args.keep
    jobdir = Path(tempfile.mkdtemp(prefix="with_vcan-"))
    try:
        initrd = jobdir / "initrd.gz"
        build_initramfs(kv, initrd, args.cache)
        job = write_job(jobdir, cmd, os.getcwd())
        console = jobdir / "console.log"
        qcmd = qemu_command(image, initrd, job, console, args.mem, args.smp, args.cpu)
        log(f"no vcan0 on this kernel: booting kernel {kv} in QEMU (TCG) for the job")
        t0 = time.monotonic()
        proc = subprocess.Popen(
            qcmd,
            stdin=subprocess.DEVNULL,
            stdout=(jobdir / "qemu.out").open("wb"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        tails = [
            Tail(jobdir / "stdout", sys.stdout.buffer),
            Tail(jobdir / "stderr", sys.stderr.buffer),
        ]
        timed_out = False
        started_at = done_at = None
        try:
            while proc.poll() is None:
                for t in tails:
                    t.pump()
                if started_at is None and (jobdir / "started").exists():
                    started_at = time.monotonic()
                    log(f"guest up after {started_at - t0:.1f} s, job running")
                if done_at is None and (jobdir / "rc").exists():
                    done_at = time.monotonic()
                if done_at is not None and time.monotonic() - done_at > POWEROFF_GRACE_S:
                    break  # the job is over and its status written: no need to wait for poweroff
                if args.timeout and time.monotonic() - t0 > args.timeout:
                    timed_out = True
                    break
                time.sleep(0.2)
        finally:
            if proc.poll() is None:
                kill_group(proc)
        for t in tails:
            t.pump()
        elapsed = time.monotonic() - t0
        if timed_out:
            log(f"timeout after {args.timeout:.0f} s: QEMU killed")
            return EXIT_TIMEOUT
        rc_file = jobdir / "rc"
        if (jobdir / "setup_error").exists():
            raise NoVcan((jobdir / "setup_error").read_text().strip())
        if not rc_file.exists():
            keep = True
            tail = ""
            for f in (console, jobdir / "qemu.out"):
                if f.exists():
                    tail += f.read_text(errors="replace")[-2000:]
            log(f"guest ended without an exit status (qemu rc {proc.returncode}); kept {jobdir}")
            if tail.strip():
                sys.stderr.write(tail.rstrip() + "\n")
            raise NoVcan("the QEMU guest did not run the job (see the console output above)")
        rc = int(rc_file.read_text().strip() or EXIT_NO_VCAN)
        log(f"guest finished in {elapsed:.1f} s, job exit status {rc}")
        return rc
    finally:
        if keep:
            log(f"job directory kept: {jobdir}")
        else:
            shutil.rmtree(jobdir, ignore_errors=True)


# --------------------------------------------------------------------------- main


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """Split runner options from the command after ``--``."""
    if "--" in argv:
        i = argv.index("--")
        own, cmd = argv[:i], argv[i + 1 :]
    else:
        own, cmd = [], argv
        while cmd and cmd[0].startswith("-"):
            own.append(cmd.pop(0))
            if (
                own[-1] in {"--mode", "--timeout", "--kernel", "--mem", "--smp", "--cache", "--cpu"}
                and cmd
            ):
                own.append(cmd.pop(0))
    p = argparse.ArgumentParser(prog="with_vcan.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=("auto", "native", "qemu"), default="auto")
    p.add_argument("--timeout", type=float, default=None, help="seconds; kill the job after")
    p.add_argument("--kernel", default=os.environ.get("WITH_VCAN_KERNEL"), help="kernel version")
    p.add_argument("--mem", type=int, default=2048, help="guest memory, MiB")
    p.add_argument("--smp", type=int, default=2, help="guest CPUs")
    p.add_argument("--cpu", default="max", help="QEMU CPU model (numpy needs x86-64-v2)")
    p.add_argument(
        "--cache", default="loose", choices=("none", "loose", "mmap"), help="9p cache mode"
    )
    p.add_argument("--keep", action="store_true", help="keep the job directory")
    p.add_argument("--probe", action="store_true", help="only say how vcan0 would be provided")
    args = p.parse_args(own)
    if not cmd and not args.probe:
        p.error("no command given (use: with_vcan.py [options] -- CMD [ARG...])")
    return args, cmd


class Terminated(KeyboardInterrupt):
    """SIGTERM received."""


def _terminate(signum: int, frame: object) -> None:
    """SIGTERM: unwind (the finally blocks kill QEMU and clean up)."""
    raise Terminated


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    args, cmd = parse_args(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        if args.mode in ("auto", "native"):
            if args.probe and vcan0_exists():
                print("native")
                return 0
            ok, created, reason = (False, False, "") if args.probe else try_native_setup()
            if ok:
                return run_native(cmd, args.timeout, created)
            if args.mode == "native":
                raise NoVcan(reason)
            if reason:
                log(reason)
        if args.probe:
            kv, _ = find_kernel(args.kernel)
            find_busybox()
            for name in MODULES:
                try:
                    module_file(kv, name)
                except FileNotFoundError:
                    if name not in OPTIONAL_MODULES:
                        raise NoVcan(f"kernel {kv} has no module {name}") from None
            if shutil.which("qemu-system-x86_64") is None:
                raise NoVcan("no qemu-system-x86_64 (install qemu-system-x86)")
            print(f"qemu {kv}")
            return 0
        return run_qemu(cmd, args)
    except NoVcan as exc:
        log(f"cannot provide vcan0: {exc}")
        return EXIT_NO_VCAN
    except KeyboardInterrupt as exc:
        log("terminated" if isinstance(exc, Terminated) else "interrupted")
        return 143 if isinstance(exc, Terminated) else 130


if __name__ == "__main__":
    sys.exit(main())
