"""SIGTERM as an exception: ``kestrel fly`` and ``kestrel endurance`` unwind on it (stopping
the bridge, closing and writing their files) and exit 143."""
from __future__ import annotations

import signal


class Terminated(BaseException):
    """SIGTERM arrived: unwind (stopping the bridge, closing the files) and exit 143.
    A BaseException, so that no ``except Exception`` on the way swallows it."""


def on_sigterm_raise():
    """SIGTERM → :class:`Terminated` in the main thread (once: a second SIGTERM during the
    clean-up is ignored). Returns the previous handler (None off the main thread)."""
    fired = []

    def handler(signum, frame):
        if not fired:
            fired.append(signum)
            raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        return None
