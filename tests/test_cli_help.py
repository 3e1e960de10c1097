"""Every command and option of ``tacdex`` explains itself in ``--help``."""

from __future__ import annotations

import argparse

import pytest

from tacdex.cli import build_parser, main


def _commands(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ("tacdex",)
) -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """(command path, parser) of every command and subcommand, depth first."""
    found = [(path, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                found += _commands(child, (*path, name))
    return found


COMMANDS = _commands(build_parser())


def test_the_command_tree_is_complete() -> None:
    names = {" ".join(path) for path, _ in COMMANDS}
    for cmd in ("tacdex eval", "tacdex dataset process", "tacdex push train-lms", "tacdex train"):
        assert cmd in names


@pytest.mark.parametrize("path,parser", COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_every_option_has_help_text(path: tuple[str, ...], parser: argparse.ArgumentParser) -> None:
    missing = [
        action.option_strings[0] if action.option_strings else action.dest
        for action in parser._actions
        if not isinstance(action, argparse._SubParsersAction)
        and action.help not in (argparse.SUPPRESS,)
        and not (action.help or "").strip()
    ]
    assert not missing, f"{' '.join(path)}: no help text for {missing}"


@pytest.mark.parametrize("path", [("dataset", "generate"), ("push", "train-lms")])
def test_help_prints_and_exits_zero(path: tuple[str, ...], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*path, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: tacdex " + " ".join(path))


def test_version(capsys) -> None:
    from tacdex import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"tacdex {__version__}"


def test_the_version_is_the_package_metadata_s() -> None:
    import tomllib
    from pathlib import Path

    from tacdex import __version__

    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    assert tomllib.loads(pyproject.read_text())["project"]["version"] == __version__
