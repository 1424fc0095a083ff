"""The command line as a newcomer meets it: names, --help, --version, completion, docs."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mavsearch import cli
from mavsearch.scenario import ScenarioError, bundled_scenarios, find_scenario, load_scenario

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def test_bundled_scenarios_are_the_missions_folder() -> None:
    names = bundled_scenarios()
    assert set(names) == {p.stem for p in (REPO / "missions").glob("*.toml")}
    assert names["demo"].samefile(REPO / "missions" / "demo.toml")


def test_a_bare_name_resolves_to_the_bundled_scenario(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper-5.2-moving-targets").name == "paper-5.2-moving-targets"
    assert load_scenario("demo.toml").name == "demo"
    # A file of that name here is what the user means: it wins over the bundled one.
    (tmp_path / "demo").write_text("name = 'x'\n")
    assert find_scenario("demo") == Path("demo")
    # A path is never looked up among the bundled scenarios.
    with pytest.raises(ScenarioError, match=r"no such file$"):
        load_scenario("sub/demo")


def test_an_unknown_name_lists_the_bundled_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["simulate", "nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "nosuch" in err and "paper-5.2-moving-targets" in err


def test_missions_lists_every_bundled_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["missions", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(bundled_scenarios())
    demo = next(r for r in rows if r["name"] == "demo")
    assert demo["vehicles"] == 3 and demo["grid"] == [16, 12]
    assert cli.main(["missions"]) == 0
    assert "paper-5.4-member-failure" in capsys.readouterr().out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        cli.main(["--version"])
    assert done.value.code == 0
    assert re.fullmatch(r"mavsearch \d+\.\d+\.\d+\S*\n", capsys.readouterr().out)


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_command_help_shows_an_example(command: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    text = capsys.readouterr().out
    examples = text.split("examples:\n", 1)[1]
    assert f"mavsearch {command}" in examples


def _complete(line: str) -> list[str]:
    """What bash offers for ``line`` + TAB, via the hook ``mavsearch completion bash`` prints."""
    script = (f'eval "$(mavsearch completion bash)"\n'
              f'COMP_LINE={line!r}; COMP_POINT=${{#COMP_LINE}}; COMP_TYPE=9\n'
              'COMP_WORDS=($COMP_LINE); COMP_CWORD=$(( ${#COMP_WORDS[@]} - 1 ))\n'
              '_python_argcomplete mavsearch\nprintf "%s\\n" "${COMPREPLY[@]}"\n')
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    out = subprocess.run(["bash", "-c", script], capture_output=True, text=True, env=env,
                         timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    return [w.strip() for w in out.stdout.splitlines() if w.strip()]


@pytest.mark.skipif(shutil.which("bash") is None or not (BIN / "mavsearch").exists(),
                    reason="needs bash and the installed mavsearch script")
def test_bash_completion_knows_commands_flags_choices_and_scenarios() -> None:
    assert _complete("mavsearch si") == ["simulate"]
    assert set(_complete("mavsearch ")) >= set(cli.COMMANDS)
    assert "--range-m" in _complete("mavsearch simulate demo --ra")
    assert _complete("mavsearch simulate demo --policy l") == ["lawnmower"]
    assert set(_complete("mavsearch demo paper-5.")) == {
        n for n in bundled_scenarios() if n.startswith("paper-5.")}


DOC_REF = re.compile(r"\b((?:docs|missions|benchmarks|tests)/[\w./*-]*[\w*])")


def _texts() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")),
            *sorted((REPO / "mavsearch").rglob("*.py")),
            *sorted((REPO / "sim_autopilot").rglob("*.py"))]


@pytest.mark.parametrize("path", _texts(), ids=lambda p: str(p.relative_to(REPO)))
def test_docs_cite_only_files_that_exist(path: Path) -> None:
    for ref in DOC_REF.findall(path.read_text(encoding="utf-8")):
        if "*" in ref:  # a pattern (missions/*.toml)
            continue
        assert (REPO / ref).exists(), \
            f"{path.relative_to(REPO)} cites {ref}, which does not exist"


def _readme_flags() -> dict[str, set[str]]:
    """Flags the README's command blocks name, per command (``mavsearch X`` / ``sim-autopilot``);
    indented lines continue the synopsis above them."""
    found: dict[str, set[str]] = {}
    blocks = re.findall(r"```sh\n(.*?)```", (REPO / "README.md").read_text(encoding="utf-8"),
                        flags=re.S)
    for block in blocks:
        current = None
        for line in block.splitlines():
            head = re.match(r"(?:mavsearch (\w+)|(sim-autopilot)|python -m (sim_autopilot))\b",
                            line)
            if head:
                current = head.group(1) or "sim-autopilot"
            elif not line.startswith(" "):
                current = None
            if current:
                found.setdefault(current, set()).update(re.findall(r"--[a-z][a-z0-9-]*", line))
    return found


def _parser_flags() -> dict[str, set[str]]:
    from sim_autopilot.cli import build_parser as emulator_parser

    out: dict[str, set[str]] = {}
    sub = next(a for a in cli.build_parser()._actions
               if isinstance(a, argparse._SubParsersAction))
    for name, parser in [*sub.choices.items(), ("sim-autopilot", emulator_parser())]:
        out[name] = {o for a in parser._actions for o in a.option_strings
                     if o.startswith("--") and o != "--help"}
    return out


@pytest.mark.parametrize("command", [*sorted(cli.COMMANDS), "sim-autopilot"])
def test_readme_synopsis_lists_every_flag(command: str) -> None:
    missing = _parser_flags()[command] - _readme_flags().get(command, set())
    assert not missing, f"README.md's synopsis of {command} lacks {sorted(missing)}"
