"""Child processes that never run the caller's ``__main__`` again.

CPython's ``spawn`` and ``forkserver`` start a child by sending it
``multiprocessing.spawn.get_preparation_data()``, which names the parent's
main module (``init_main_from_name`` from ``__main__.__spec__``, else
``init_main_from_path`` from ``__main__.__file__``); the child's
``spawn.prepare`` then runs that module again as ``__mp_main__`` before it
unpickles its work. A script without an ``if __name__ == "__main__"`` guard
would start its job again in every child (which multiprocessing refuses: the
child dies), and stdin (``__file__ == "<stdin>"``) cannot be run again at
all. The children of this project (Monte Carlo workers, the background
trainer) need nothing from ``__main__``: their work is importable from the
packages. :func:`main_module_hidden` takes the two attributes away while a
child is launched.
"""

from __future__ import annotations

import sys
import threading
from contextlib import contextmanager

__all__ = ["main_module_hidden"]

_MAIN_LOCK = threading.Lock()


@contextmanager
def main_module_hidden():
    """While a child process is launched: the caller's ``__main__`` without ``__file__`` and ``__spec__``.

    They are absent while the preparation data is taken and the process
    object pickled, and restored right after (under a lock, so two launches
    never restore each other's state): the child is told of no main module
    and imports only what it unpickles. A module without either attribute
    (``python -c``, a notebook's ``__main__``) is left as it is.
    """
    main = sys.modules.get("__main__")
    names = ("__file__", "__spec__")
    with _MAIN_LOCK:
        if main is None or not any(getattr(main, n, None) is not None for n in names):
            yield
            return
        saved = {n: main.__dict__[n] for n in names if n in main.__dict__}
        try:
            main.__dict__.pop("__file__", None)
            main.__dict__["__spec__"] = None
            yield
        finally:
            main.__dict__.pop("__spec__", None)
            main.__dict__.update(saved)
