"""The ``sasse`` console script and ``python -m sasse``: Ctrl-C from the first instruction.

``main`` enters its ``try`` before anything of sasse is imported (``sasse/__init__.py``
imports nothing either: its names are lazy), so a SIGINT while the command line, OpenCV
or scikit-learn are still importing prints one line, ``sasse CMD: interrupted`` (or
``sasse: interrupted`` before the command is known), and exits 130 like one during the
work.  Once the command has returned, a SIGINT while the interpreter shuts down (joining
worker threads and processes) ends the process at once, with the same line if none was
printed yet.  What comes before this module runs is the interpreter's: a SIGINT during its
own start (the first tens of milliseconds, before Python installs a handler) kills the
process silently, as it would any program.  ``--debug`` shows the traceback instead.
"""
import signal
import sys

#: The ``sasse CMD: interrupted`` line has been printed (by :func:`interrupted`).
_reported = False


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
        from sasse import cli

        code = cli.main()
    except KeyboardInterrupt:
        if "--debug" in sys.argv[1:]:
            raise
        _quiet_sigint()
        code = interrupted(_command_name(sys.argv[1:]))
    _quiet_sigint()
    return code


def _quiet_sigint():
    """From here on a SIGINT ends the process at once (no traceback from a join at shutdown);
    an ignored SIGINT (a background job) stays ignored."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _exit_on_sigint)


if __name__ == "__main__":
    sys.exit(main())
