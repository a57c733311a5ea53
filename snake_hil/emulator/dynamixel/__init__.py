"""Emulated MX-64 servos on one half-duplex link: devices, chain timing, links (pty, in process).

Its port schemes (``emulated:``, ``inproc:``) are named in :data:`snake_hil.ports.SCHEME_HANDLERS`
and imported when a URL of theirs is opened."""
