"""The README and the docs stay true: generated tables current, CI runs the command they give,
their code runs, and every file they (or a comment) cite is in the repository."""
from __future__ import annotations

import io
import re
import subprocess
import sys
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_tables_are_current():
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "readme_tables.py"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    m = re.search(r"# Tests \(the same command CI runs\)\n(.+)\n", readme)
    assert m, "README has no test command"
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert m.group(1).strip() in ci_lines


# ------------------------------------------------------------------ citations point at real files

# What counts as a citation of a file: a path or name with one of these endings.
CITED = r"(?<![\w./*-])((?:\.\.?/)?(?:[\w.-]+/)*[\w-]+\.(?:md|py|c|h|toml))(?![\w/-])"
SKIP_DIRS = {".git", ".venv", "dist", "build", "results", "__pycache__", ".pytest_cache", "node_modules"}
# Files that are not the kit's and are named as such: written into an FMU at build time, or
# part of another project (the FMI standard, CPython, fmu-manipulation-toolbox).
NOT_OURS = {"uavarm_core/_build_id.py": "written into each FMU by uavarm.build",
            "_build_id.py": "written into each FMU by uavarm.build",
            "Python.h": "CPython's C API", "site.py": "CPython's site module",
            "math.h": "the C standard library's header",
            "fmi2TypesPlatform.h": "FMI 2.0 standard headers", "fmi2FunctionTypes.h": "FMI 2.0 standard headers",
            "container/container.c": "fmu-manipulation-toolbox's container source",
            "study.toml": "a study file the user writes for uavarm sweep --spec",
            "results/sweep_circle_coordinated/study.toml": "the copy of the study a sweep writes"}


def _repository_files() -> list[Path]:
    out = []
    for path in ROOT.rglob("*"):
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]):
            continue
        if path.is_file():
            out.append(path)
    return out


def _prose(path: Path) -> list[tuple[int, str]]:
    """(line, text) of what a reader reads as documentation: a whole Markdown file, the
    comments and docstrings of Python, the comments of C."""
    text = path.read_text(encoding="utf-8", errors="replace")
    if path.suffix == ".md":
        return list(enumerate(text.splitlines(), start=1))
    if path.suffix == ".py":
        found = []
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.COMMENT or (tok.type == tokenize.STRING and tok.string.lstrip("rbuRBU")[:3] in ('"""', "'''")):
                found += [(tok.start[0] + i, line) for i, line in enumerate(tok.string.splitlines())]
        return found
    if path.suffix in (".c", ".h"):
        return [(text[:m.start()].count("\n") + 1, m.group(0)) for m in re.finditer(r"/\*.*?\*/|//[^\n]*", text, re.S)]
    if path.name == "run" or path.suffix == ".toml":
        return [(i, line) for i, line in enumerate(text.splitlines(), start=1) if line.lstrip().startswith("#")]
    return []


def _exists(cited: str, source: Path, names: set, rels: set) -> bool:
    candidates = [(source.parent / cited).resolve(), (ROOT / cited).resolve(), (ROOT / "fmu_src" / cited).resolve()]
    if any(c.is_file() and ROOT in c.parents for c in candidates):
        return True
    if "/" not in cited:
        return cited in names  # a bare module or document name
    return any(r.endswith("/" + cited) for r in rels)


def test_docs_and_comments_cite_only_files_in_the_repository():
    files = _repository_files()
    names = {p.name for p in files}
    rels = {p.relative_to(ROOT).as_posix() for p in files}
    sections = {m.group(1) for m in re.finditer(r"^#+ (.+)$", (ROOT / "docs" / "model.md").read_text(), re.M)}
    bad = []
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        for line_no, line in _prose(path):
            where = f"{rel}:{line_no}"
            if "../shared" in line:
                bad.append(f"{where}: cites ../shared, outside the repository")
            for cited in re.findall(CITED, line):
                if cited not in NOT_OURS and not _exists(cited, path, names, rels):
                    bad.append(f"{where}: cites {cited}, which is not in the repository")
            for section in re.findall(r'docs/model\.md, "([^"]+)"', line):
                if section not in sections:
                    bad.append(f"{where}: cites docs/model.md section {section!r}, which it does not have")
            if path.suffix == ".md":
                for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", line):
                    if not re.match(r"[a-z]+://", target) and not (path.parent / target).exists():
                        bad.append(f"{where}: links to {target}, which is not in the repository")
    assert not bad, "\n".join(bad)


def test_the_citation_check_finds_a_missing_file(tmp_path):
    # the check above must be able to fail: a docstring citing a file that is not there
    src = tmp_path / "mod.py"
    src.write_text('"""See MODEL.md section 2 and docs/model.md."""\n# and ../shared/x\n')
    found = [c for _, line in _prose(src) for c in re.findall(CITED, line)]
    assert found == ["MODEL.md", "docs/model.md"]
    files = _repository_files()
    names, rels = {p.name for p in files}, {p.relative_to(ROOT).as_posix() for p in files}
    assert not _exists("MODEL.md", ROOT / "README.md", names, rels)
    assert _exists("docs/model.md", ROOT / "README.md", names, rels)
    assert _exists("fastdyn.py", ROOT / "README.md", names, rels)


# ------------------------------------------------------------------ the README's code runs

# Which fenced lines run: every ```python block whole, and every line of a ```sh block that
# is a `uavarm` command. The Quick start's lines make a venv and install the kit (CI runs
# exactly that command, see test_ci_runs_the_readme_test_command) and `uavarm demo` takes
# minutes: they are not run here. A `uavarm run` line is run as written with `--t-end 0.3
# --no-plots` appended (the last --t-end wins), so it is checked to parse, to name a valid
# scenario, mode and overrides, and to run, in a fraction of the CI budget.
RUN_SHORT = ["--t-end", "0.3", "--no-plots"]
# A `uavarm sweep` line runs its study on the pure core, one worker, just into the circle's
# measurement window: it is checked to parse, to draw its samples and to write its rows.
SWEEP_SHORT = ["--t-end", "5.05", "--engine", "core", "--workers", "1", "--no-plots", "--no-progress"]


def _fenced(kind: str) -> list[str]:
    readme = (ROOT / "README.md").read_text()
    return re.findall(rf"^```{kind}\n(.*?)^```", readme, re.S | re.M)


@pytest.fixture
def readme_cwd(dist, tmp_path):
    """A working folder where ``dist`` is the session's FMUs, as after ``uavarm build``."""
    (tmp_path / "dist").symlink_to(dist, target_is_directory=True)
    return tmp_path


def test_readme_has_the_code_it_promises():
    assert len(_fenced("python")) >= 1
    commands = [line for block in _fenced("sh") for line in block.splitlines() if line.startswith("uavarm ")]
    assert {c.split()[1] for c in commands} >= {"list", "run", "check-steps"}


@pytest.mark.parametrize("index", range(len(_fenced("python"))))
def test_readme_python_blocks_run(readme_cwd, index):
    code = _fenced("python")[index]
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=readme_cwd,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _sh_commands():
    out = []
    for block in _fenced("sh"):
        block = re.sub(r"\\\n\s*", " ", block)  # a command continued on the next line
        for line in block.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line.startswith("uavarm "):
                out.append(" ".join(line.split()))
    return out


@pytest.mark.parametrize("line", _sh_commands())
def test_readme_uavarm_lines_run(readme_cwd, dist, line):
    import shlex

    args = shlex.split(line)[1:]
    if args[0] == "run":
        args += RUN_SHORT + ["--out", str(readme_cwd / "results")]
    elif args[0] == "sweep":
        args += SWEEP_SHORT + ["--out", str(readme_cwd / "results" / "sweep")]
    proc = subprocess.run([sys.executable, "-m", "uavarm.cosim", "--dist", str(dist), *args], capture_output=True,
                          text=True, cwd=readme_cwd, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
