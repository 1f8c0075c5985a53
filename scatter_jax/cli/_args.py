"""What the command-line tools share: bad input is one line on stderr and exit status 2, no traceback."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from scatter_jax.schema._schema import SceneError

EXIT_BAD_INPUT = 2


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose own errors (unknown flags, missing arguments) raise `SceneError` instead of exiting."""

    def error(self, message):
        raise SceneError(f"{self.prog}: {message}")


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def compilation_cache_dir() -> Path:
    """Where the command-line tools keep JAX's persistent compilation cache: `$JAX_COMPILATION_CACHE_DIR` if
    set, else `scatter_jax/xla` under `$XDG_CACHE_HOME` (default ~/.cache)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "scatter_jax" / "xla"


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache on, every program cached (no minimum compile time): a second
    `scatter-render` or `scatter-fit` of the same scene shape compiles nothing. Where the variable
    `JAX_COMPILATION_CACHE_DIR` is set (the test suite's temporary one), JAX already reads it and its settings
    are left as they are."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def run_main(run, argv=None) -> None:
    """Call `run(argv)` and exit with its status; bad input exits 2 with one line, an interrupt 130; a warning
    (e.g. a scene asking for what it cannot get) is one line on stderr. JAX's compilation cache is on
    (`enable_compilation_cache`)."""
    enable_compilation_cache()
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
