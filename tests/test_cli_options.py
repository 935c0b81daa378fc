"""dahl_gym.cli_options: an option's default written once, in the value and the help."""

import argparse

import pytest

from dahl_gym.cli_options import add_flag, add_number, add_string


@pytest.mark.parametrize(
    ("default", "note", "shown", "parsed"),
    [
        (3000, "", "(default 3000)", 12),
        (20.0, "", "(default 20)", 12.0),
        (1e-3, "; 0: off", "(default 0.001; 0: off)", 12.0),
    ],
)
def test_add_number_types_and_prints_its_default(default, note, shown, parsed):
    parser = argparse.ArgumentParser()
    add_number(parser, "--count", default, "how many", note=note, metavar="N")
    (action,) = [a for a in parser._actions if a.dest == "count"]
    assert action.help == f"how many {shown}"
    assert action.metavar == "N"
    assert parser.parse_args([]).count == default
    value = parser.parse_args(["--count", "12"]).count
    assert value == parsed and type(value) is type(default)


@pytest.mark.parametrize("default", [None, True, "3", (1, 2)])
def test_add_number_refuses_a_default_that_is_not_a_number(default):
    with pytest.raises(TypeError, match="--count: add_number takes an int or float default"):
        add_number(argparse.ArgumentParser(), "--count", default, "how many")


def test_add_string_prints_its_default_and_passes_the_rest_on():
    parser = argparse.ArgumentParser()
    add_string(parser, "--out", "runs/x", "output folder", note="; made if missing", metavar="DIR")
    (action,) = [a for a in parser._actions if a.dest == "out"]
    assert action.help == "output folder (default runs/x; made if missing)"
    assert action.metavar == "DIR" and action.type is None
    assert parser.parse_args([]).out == "runs/x"
    assert parser.parse_args(["--out", "y"]).out == "y"


@pytest.mark.parametrize("default", [None, 3, ("a",)])
def test_add_string_refuses_a_default_that_is_not_a_string(default):
    with pytest.raises(TypeError, match="--out: add_string takes a str default"):
        add_string(argparse.ArgumentParser(), "--out", default, "output folder")


def test_add_flag_is_off_unless_given_and_keeps_its_help():
    parser = argparse.ArgumentParser()
    add_flag(parser, "--keep-buffer", "keep the replay buffer")
    (action,) = [a for a in parser._actions if a.dest == "keep_buffer"]
    assert action.help == "keep the replay buffer"
    assert parser.parse_args([]).keep_buffer is False
    assert parser.parse_args(["--keep-buffer"]).keep_buffer is True
    with pytest.raises(SystemExit):
        parser.parse_args(["--keep-buffer", "yes"])
