"""What the command-line tools share: bad input is one line on stderr and exit status 2, no traceback."""

from __future__ import annotations

import argparse
import sys
import warnings

from scatter_jax.schema._schema import SceneError

EXIT_BAD_INPUT = 2


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose own errors (unknown flags, missing arguments) raise `SceneError` instead of exiting."""

    def error(self, message):
        raise SceneError(f"{self.prog}: {message}")


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def run_main(run, argv=None) -> None:
    """Call `run(argv)` and exit with its status; bad input exits 2 with one line, an interrupt 130; a warning
    (e.g. a scene asking for what it cannot get) is one line on stderr."""
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning
    try:
        code = run(argv)
    except SceneError as e:
        print(f"error: {e}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except (ValueError, OSError) as e:  # image reading and writing, the file system
        print(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        code = 130
    finally:
        warnings.showwarning = shown
    sys.exit(code)
