"""The one way tests run the CLI: ``call(args)`` -> (exit code, stdout, stderr)
of ``mnn ARGS`` through the console entry point, as a user's shell would see it."""

from __future__ import annotations

import contextlib
import io

from mnn_cli.main import main


def call(args) -> tuple:
    """(exit code, stdout, stderr) of ``mnn ARGS`` through the console entry point."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in args])
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return code, out.getvalue(), err.getvalue()
