"""The ``sasse`` console script and ``python -m sasse``: Ctrl-C from the first instruction.

``main`` enters its ``try`` before anything of sasse is imported (``sasse/__init__.py``
imports nothing either: its names are lazy), so a SIGINT while the command line, OpenCV
or scikit-learn are still importing prints one line, ``sasse CMD: interrupted`` (or
``sasse: interrupted`` before the command is known), and exits 130 like one during the
work.  Its handler records the signal as well as raising KeyboardInterrupt, so one that
library code swallows is raised again once the imports are done
(:func:`raise_if_interrupted`); an error chained to a KeyboardInterrupt counts as one
(:func:`caused_by_interrupt`).  Once the command has returned, a SIGINT while the
interpreter shuts down (joining worker threads and processes) ends the process at once,
with the same line if none was printed yet; an interrupted run ends through
:func:`_exit_now`.  What comes before this module runs is the interpreter's: a SIGINT during its
own start (the first tens of milliseconds, before Python installs a handler) kills the
process silently, as it would any program.  ``--debug`` shows the traceback instead.
"""
import signal
import sys

#: The ``sasse CMD: interrupted`` line has been printed (by :func:`interrupted`).
_reported = False
#: A SIGINT reached this process's handler (:func:`_on_sigint`).
_pending = False


def _on_sigint(signum, frame):
    global _pending
    _pending = True
    raise KeyboardInterrupt


def _unraisable(info):
    """A KeyboardInterrupt raised where Python cannot propagate it (a weakref callback of
    the import machinery, a ``__del__``) is recorded, not printed: the pending flag raises
    it again (:func:`raise_if_interrupted`, or the next handled signal).  Anything else
    goes to the default hook."""
    if isinstance(info.exc_value, KeyboardInterrupt) or info.exc_type is KeyboardInterrupt:
        return
    sys.__unraisablehook__(info)


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a SIGINT arrived and its KeyboardInterrupt was swallowed
    (a bare ``except`` in a library, an extension whose import clears Python errors):
    the command line calls this once its imports are done."""
    if _pending:
        raise KeyboardInterrupt


def interrupted(name: str) -> int:
    """Print ``NAME: interrupted`` on stderr (after a newline that ends a progress bar's
    line on a terminal) and return 130, the exit status of a Ctrl-C."""
    global _reported
    try:
        lead = "\n" if sys.stderr.isatty() else ""
        print(f"{lead}{name}: interrupted", file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass                        # stderr closed: the exit status still says it
    _reported = True
    return 130


def caused_by_interrupt(e: BaseException) -> bool:
    """Whether ``e`` is a KeyboardInterrupt, follows a SIGINT that reached the handler, or
    was raised while one unwound, or from one:
    Python 3.11 turns a KeyboardInterrupt inside ``__set_name__`` (while a module
    that is being imported creates a class) into a RuntimeError caused by it, and a
    cleanup that fails during the unwinding chains its error to it."""
    if _pending:                    # a SIGINT reached the handler: an extension's import
        return True                 # (numpy's) may have turned it into an ImportError
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _command_name(argv) -> str:
    """``sasse CMD`` for the first non-option argument if it names a command, else ``sasse``."""
    cli = sys.modules.get("sasse.cli")
    names = {c for _, c, _ in getattr(cli, "COMMANDS", ())}
    first = next((a for a in argv if not a.startswith("-")), None)
    return f"sasse {first}" if first in names else "sasse"


def _exit_on_sigint(signum, frame):
    import os

    if not _reported:
        interrupted(_command_name(sys.argv[1:]))
    os._exit(130)


def main() -> int:
    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            sys.unraisablehook = _unraisable
            signal.signal(signal.SIGINT, _on_sigint)
        from sasse import cli

        code = cli.main()
    except BaseException as e:
        if not caused_by_interrupt(e) or "--debug" in sys.argv[1:]:
            raise
        _quiet_sigint()
        code = interrupted(_command_name(sys.argv[1:]))
    _quiet_sigint()
    if _reported:
        _exit_now(code)
    return code


def _exit_now(code):
    """End an interrupted run here, after the ``atexit`` functions (the unwinding has run
    every ``finally``): a KeyboardInterrupt that passed through code the interpreter ran
    from C (``PyRun_String``, as some extensions do at import) leaves a flag by which the
    interpreter would kill itself with SIGINT at exit, after the line was printed."""
    import atexit
    import os

    try:
        atexit._run_exitfuncs()     # what a normal exit runs first: pools joined, semaphores freed
    except BaseException:
        pass
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _quiet_sigint():
    """From here on a SIGINT ends the process at once (no traceback from a join at shutdown);
    an ignored SIGINT (a background job) stays ignored."""
    if signal.getsignal(signal.SIGINT) in (signal.default_int_handler, _on_sigint):
        signal.signal(signal.SIGINT, _exit_on_sigint)


if __name__ == "__main__":
    sys.exit(main())
