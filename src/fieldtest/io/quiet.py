"""Library log lines and warnings kept off stderr while a library reads a file.

Standard library only, so a command can use it before it loads anything else.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import sys
import traceback
import warnings
from collections.abc import Iterator


@contextlib.contextmanager
def quiet(*loggers: str) -> Iterator[None]:
    """Silence a library's log lines and numpy's RuntimeWarnings while it reads a file.

    What the library would log about a file becomes an :class:`IngestError` of ours instead,
    so nothing but fieldtest's own messages reaches stderr.
    """
    # libraries such as npTDMS set a level on each module's logger, so the children are set too
    def ours(name: str) -> bool:
        return any(name == p or name.startswith(p + ".") for p in loggers)

    names = [n for n in logging.root.manager.loggerDict if ours(n)]
    saved = [(logging.getLogger(n), logging.getLogger(n).level) for n in {*loggers, *names}]
    for logger, _ in saved:
        logger.setLevel(logging.CRITICAL + 1)
    hook = sys.unraisablehook

    def drop_library_finalizers(unraisable) -> None:
        # e.g. asammdf's MDF4.__del__ fails on a file it could not open: the open already raised
        # the object is the failing __del__ itself (a function of the library's module) or its instance
        module = getattr(unraisable.object, "__module__", None) or getattr(type(unraisable.object), "__module__", "")
        if not ours(module):
            hook(unraisable)

    sys.unraisablehook = drop_library_finalizers
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            yield
    except SystemExit:
        # a command's own exit (sys.exit after its runs): no library object is half-built, and
        # freeing the frames of a process that ends costs a full collection (0.1 s with the
        # libraries loaded)
        raise
    except BaseException as exc:
        # a half-built library object lives on in the traceback's frames, and its finalizer would run
        # (and complain) after this block; free it here, keeping the traceback's lines for --verbose
        chain, done = [exc], set()
        while chain:
            link = chain.pop()
            done.add(id(link))
            traceback.clear_frames(link.__traceback__)
            chain += [e for e in (link.__cause__, link.__context__) if e is not None and id(e) not in done]
        gc.collect()
        raise
    finally:
        sys.unraisablehook = hook
        for logger, level in saved:
            logger.setLevel(level)
