"""The pure functional core: frames with timestamps in, mass estimates out.

Nothing in this package touches files, sockets, clocks or the process environment, so that a log
replayed offline yields exactly the estimates the daemon publishes live. It imports only
``canmass.config`` (the vehicle description) and numpy/scipy/cantools.
"""
