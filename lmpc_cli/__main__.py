"""``python -m lmpc_cli ARGS`` is ``lmpc ARGS`` (used by :func:`lmpc_cli.sitl.spawn`)."""

from .cli import entry

if __name__ == "__main__":  # pragma: no cover - run as a program
    entry(prog_name="lmpc")
