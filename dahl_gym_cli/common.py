"""What every subcommand shares: the bad-input error (exit code 2), the atomic file write
and the options several share (--model, --no-progress)."""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
from pathlib import Path

from dahl_gym.cli_options import add_flag


class InputError(Exception):
    """Bad user input; reported on stderr with exit code 2."""


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file, so no half-written file remains."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


MODEL_SUFFIXES = (".yaml", ".yml")


def add_model_option(p: argparse.ArgumentParser, whose: str) -> None:
    """``--model MODEL.yaml`` (``args.model_file``, checked by :func:`model_arg`): ``whose``
    model ("the controllers'") is an identified arm's instead of the paper's."""
    p.add_argument(
        "--model",
        dest="model_file",
        metavar="MODEL.yaml",
        help=f"{whose} model: an identified arm (dahl-gym identify) instead of the paper's",
    )


def add_no_progress_option(p: argparse.ArgumentParser, what: str = "no progress bar") -> None:
    """``--no-progress`` (``args.no_progress``): the command's progress bars off."""
    add_flag(p, "--no-progress", what)


def model_arg(args: argparse.Namespace):
    """The --model file, checked before anything runs or is written (None if not given)."""
    path = getattr(args, "model_file", None)
    if path is None:
        return None
    from dahl_gym.identification.model_file import ModelFileError, load_model

    try:
        load_model(path)
    except ModelFileError as exc:
        raise InputError(f"--model: {exc}") from None
    return path


@contextlib.contextmanager
def extra_needed(message: str = ""):
    """An ImportError inside (an optional extra not installed) becomes an InputError:
    ``message`` (which names the extra) followed by the import's own text."""
    try:
        yield
    except ImportError as exc:
        raise InputError(f"{message}{exc}") from None
