"""Options made from config dataclasses: default, type and help come from the field."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.options import add_field, add_fields, field_docs, fields_from_args


@dataclass(frozen=True)
class Toy:
    """A config with one field of each kind the command line uses."""

    count: int = 3
    """How many (at least 1)."""
    rate: float = 0.0
    """Chance per step; 50 % is 0.5."""
    name: str | None = None
    """A file, or None for the built-in one."""
    sizes: tuple[str, ...] = ()
    """Size classes; empty = all."""
    verbose: bool = False
    """Say more."""
    checked: bool = True
    """Check the input first."""
    decided: bool | None = None
    """None = decided by the kind."""
    undocumented: int = 7


def _parser(**kwargs) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="toy")
    add_fields(parser, Toy, ("count", "rate", "name", "sizes", "verbose", "checked", "decided"))
    add_field(parser, Toy(undocumented=9), "undocumented", "--other", **kwargs)
    return parser


def test_docstrings_under_fields_are_read_on_one_line() -> None:
    docs = field_docs(Toy)
    assert docs["count"] == "How many (at least 1)."
    assert docs["rate"] == "Chance per step; 50 % is 0.5."
    assert "undocumented" not in docs


def test_unset_options_leave_the_config_defaults() -> None:
    args = _parser().parse_args([])
    assert Toy(**fields_from_args(Toy, args)) == Toy(undocumented=9)


def test_each_kind_of_field_parses_to_its_type() -> None:
    argv = "--count 5 --rate 0.25 --name a.toml --sizes small large --verbose --no-checked "
    argv += "--decided --other 2"
    config = Toy(**fields_from_args(Toy, _parser().parse_args(argv.split())))
    assert config == Toy(5, 0.25, "a.toml", ("small", "large"), True, False, True, 2)


def test_help_is_the_docstring_with_the_default_and_percent_signs_survive() -> None:
    page = _parser().format_help()
    assert "How many (at least 1). (default: 3)" in " ".join(page.split())
    assert "50 % is 0.5" in page
    assert "(default: 9)" in page  # an instance's value, not the class default


def test_keyword_arguments_win_over_the_field() -> None:
    parser = _parser(choices=(1, 2), help="pick one")
    with pytest.raises(SystemExit):
        parser.parse_args(["--other", "3"])
    assert "pick one" in parser.format_help()


@settings(max_examples=15, deadline=None)
@given(st.integers(min_value=-(10**6), max_value=10**6), st.floats(0, 1))
def test_given_values_come_back_unchanged(count: int, rate: float) -> None:
    args = _parser().parse_args(["--count", str(count), "--rate", repr(rate)])
    config = Toy(**fields_from_args(Toy, args))
    assert (config.count, config.rate) == (count, rate)


def test_a_union_of_two_types_is_refused() -> None:
    @dataclass
    class Bad:
        value: int | str = 0

    with pytest.raises(TypeError, match="union"):
        add_field(argparse.ArgumentParser(), Bad, "value")
