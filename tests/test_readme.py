"""The README's Python example runs as written, and its set-up lines are the ones CI uses."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _blocks(lang):
    text = (ROOT / "README.md").read_text()
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def test_readme_python_example_runs(capsys):
    (code,) = _blocks("python")
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "(2000,) (2000, 4)" in out and "(64, 1000)" in out


def test_readme_starts_with_the_two_setup_commands_and_ci_runs_the_second():
    first = _blocks("bash")[0].strip().splitlines()
    assert first[0].startswith("pip install . && evjax demo")
    assert first[1].startswith('pip install ".[test]" && python -m pytest -q -n auto')
    ci = (ROOT / ".ci" / "run").read_text()
    assert 'pip install ".[test]"' in ci and "python -m pytest -q -n auto" in ci
