"""The sample outputs in README.md and docs/*.md are what the tool prints (issue #20).

Every ```text block that starts with ``$ cdmp ...`` is run (in a scratch folder that has the
repository's ``problems/``) and its printed lines are compared with the block's: each line of the
block (but ``...`` and the progress lines) must appear in the output, in order, with the same
words and the same figures -- timings (``(0.75 s)``) are free, other numbers agree to 3 %, and
numbers below 1e-6 (rounding noise such as ``1.78e-12 mm``) only need to be below 1e-6 too.
"""

import os
import pathlib
import re
import shlex

import pytest

from cdmp.app import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: blocks not run, and why (each must still name a command that exists)
NOT_RUN: dict = {}
_NUM = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
_TIMING = re.compile(r"\(\d+(?:\.\d+)? s\)|\[\s*\d+\.\d+ s\]")


def _files(text):
    """The ```toml blocks whose first line is ``# NAME.toml``: files the commands of that page use."""
    return {m.group(1): m.group(0)[len("```toml\n"):-3]
            for m in re.finditer(r"```toml\n# ([\w.-]+\.toml)\n.*?```", text, re.S)}


def _blocks():
    out = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"```text\n(.*?)```", text, re.S):
            lines = m.group(1).rstrip("\n").split("\n")
            if lines and lines[0].startswith("$ cdmp"):
                out.append(pytest.param(lines, _files(text), id=f"{path.name}:{text[:m.start()].count(chr(10)) + 1}"))
    return out


def _shape(line):
    """The words of a line with numbers and timings taken out, and the numbers."""
    line = _TIMING.sub("(T)", line.rstrip())
    return _NUM.sub("#", line), [float(x) for x in _NUM.findall(line)]


def _same(doc_line, out_line):
    (dw, dn), (ow, on) = _shape(doc_line), _shape(out_line)
    if dw != ow or len(dn) != len(on):
        return False
    for a, b in zip(dn, on):
        if abs(a) < 1e-6 or abs(b) < 1e-6:
            if not (abs(a) < 1e-6 and abs(b) < 1e-6):
                return False
        elif abs(a - b) > 0.03 * max(abs(a), abs(b)):
            return False
    return True


def test_every_sample_block_is_found():
    ids = [p.id for p in _blocks()]
    assert any(i.startswith("README.md") for i in ids) and any(i.startswith("cli.md") for i in ids)


@pytest.mark.parametrize(("lines", "files"), _blocks())
def test_sample_output_is_what_the_tool_prints(lines, files, tmp_path, capsys, monkeypatch):
    args = [os.path.expandvars(a) for a in shlex.split(lines[0][2:])[1:]]
    assert args and args[0] in {"solve", "fit", "plan", "certify", "plot", "check", "batch", "problems"}
    if args[0] in NOT_RUN:
        assert NOT_RUN[args[0]]
        return
    work, home = tmp_path / "work", tmp_path / "home"
    work.mkdir()
    home.mkdir()
    (work / "problems").symlink_to(ROOT / "problems")
    for name, text in files.items():
        (work / name).write_text(text)
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(home))          # the default output folder is ~/cdmp-output
    monkeypatch.delenv("CDMP_OUTPUT", raising=False)
    code = cli.main(args)
    out = capsys.readouterr().out.splitlines()
    assert code == 0, out
    want = [ln for ln in lines[1:] if ln.strip() != "..." and not ln.startswith("[")]
    i = 0
    for w in want:
        while i < len(out) and not _same(w, out[i]):
            i += 1
        assert i < len(out), f"documented line not printed (or out of order):\n  {w}\nprinted:\n" + "\n".join(out)
        i += 1
    # nothing lands in the current folder unless asked: the default output is ~/cdmp-output/<name>
    made = sorted(p.name for p in work.iterdir() if p.name != "problems" and p.name not in files)
    assert made == [] or "--out" in args, made
    assert (home / "cdmp-output").is_dir() or "--out" in args
