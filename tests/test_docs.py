"""The documentation site builds without a warning, and the code examples of the docs and the README run."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: An example that cannot run here says so in its first line (e.g. it needs SLURM).
NOT_RUN = "(not run by the tests"
#: Env steps an example with a budget above LONG trains for in the tests: enough to pass the warm-up code paths.
STEPS, LONG = 150, 1000

pytest.importorskip("sphinx")  # the [docs] extra; installed with [tests], so CI runs these


def _pages() -> list[Path]:
    pages = [
        ROOT / "README.md",
        *DOCS.glob("*.md"),
        *DOCS.glob("*.rst"),
        *DOCS.glob("guide/*.md"),
        *DOCS.glob("modules/*.rst"),
    ]
    return sorted(pages)


def _examples() -> list[tuple[str, str]]:
    """``(page:line, code)`` of every Python example (markdown python blocks, reST python code blocks), once each."""
    examples: list[tuple[str, str]] = []
    for page in _pages():
        text = page.read_text()
        for match in re.finditer(r"```python\n(.*?)```", text, re.S):
            examples.append((f"{page.relative_to(ROOT)}:{text[: match.start()].count(chr(10)) + 1}", match.group(1)))
        for match in re.finditer(r"\.\. code-block:: python\n\n((?:   .*\n|\n)+)", text):
            code = "\n".join(line[3:] for line in match.group(1).splitlines())
            examples.append((f"{page.relative_to(ROOT)}:{text[: match.start()].count(chr(10)) + 1}", code))
    unique = {}
    for where, code in examples:
        unique.setdefault(code.strip(), (where, code))  # the README's examples are also the guide's
    return list(unique.values())


def test_the_site_builds_without_warnings(tmp_path):
    env = {**os.environ, "SB3_DIFFREP_DOCS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", "-d", str(tmp_path / "doctrees")]
    result = subprocess.run([*command, str(DOCS), str(tmp_path / "html")], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-5000:]
    for page in ("index", "modules/diffrep_sac", "modules/diffrep_crossq", "modules/diffrep_td3", "api", "changelog"):
        assert (tmp_path / "html" / f"{page}.html").exists(), page
    api = (tmp_path / "html" / "_autosummary" / "sb3_diffrep.diffrep_td3.diffrep_td3.html").read_text()
    assert "DiffRepTD3" in api and "policy_delay" in api  # the API reference is generated from the docstrings


@pytest.mark.parametrize("where, code", [pytest.param(where, code, id=where) for where, code in _examples()])
def test_the_docs_examples_run(where, code, tmp_path, monkeypatch):
    if NOT_RUN in code.splitlines()[0]:
        pytest.skip(code.splitlines()[0])
    learn = OffPolicyAlgorithm.learn

    def short_learn(self, total_timesteps, *args, **kwargs):
        return learn(self, STEPS if total_timesteps > LONG else total_timesteps, *args, **kwargs)

    monkeypatch.setattr(OffPolicyAlgorithm, "learn", short_learn)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, where, "exec"), {"__name__": "__docs_example__"})


RESULTS = DOCS / "results"
#: A number of a results page's prose: a decimal, or an integer of 3 digits or more that is not a budget such as 200K.
NUMBER = re.compile(r"(?<![\w.])-?\d+\.\d+(?![\w.])|(?<![\w.-])\d{3,}(?![\w.])")


def _prose(text: str) -> list[str]:
    """The lines of a markdown page outside code blocks and directives, tables, figures, headings, HTML and blanks."""
    lines, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
            continue
        if not fenced and line.strip() and not line.startswith(("|", "![", "#", "<")):
            lines.append(line)
    return lines


def test_the_results_pages_are_short_and_every_number_comes_from_the_runs():
    pages = {page.stem: page.read_text() for page in sorted(RESULTS.glob("*.md"))}
    assert {"index", "standard", "pomdp", "paper_budget", "quick", "goal"} <= set(pages)
    assert len(pages["index"].splitlines()) <= 150
    assert sum(len(_prose(text)) for text in pages.values()) <= 180
    for name, text in pages.items():
        generated = ""
        for target, options in re.findall(r"```\{include\} (\S+)\n((?::.*\n)*)", text):
            content = (RESULTS / target).read_text()
            assert content.startswith("<!-- Written by python -m sb3_diffrep.benchmark") or target.endswith("summary.md")
            for marker in re.findall(r':(?:start-after|end-before): "?([^"\n]+?)"?\n', options):
                assert marker in content, f"{name}.md includes {target} from {marker!r}, which it does not have"
            generated += content
        for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
            assert (RESULTS / image).exists(), f"{name}.md shows {image}, which is not there"
        if "## Reading" in text:
            reading = text.split("## Reading", 1)[1].split("<details>", 1)[0].split("\n#", 1)[0]
            assert len(_prose(reading)) <= 30, f"{name}.md: its reading is longer than 30 lines"
        for line in _prose(text):  # numbers typed in the prose must be those of the generated tables it includes
            for number in NUMBER.findall(re.sub(r"`[^`]*`|\[[^\]]*\]\([^)]*\)", "", line)):
                assert number in generated, f"{name}.md: {number} ({line.strip()!r}) is in none of its generated tables"
