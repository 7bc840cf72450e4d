"""Every command README.md and doc/*.md show in a shell block is run here, as written.

The docs are the one place the commands live. A fenced block tagged ``sh`` is a block of shell
commands: each command (a line, with ``\\`` continuations) is run by bash, in order, in a scratch copy
of the repository (its git-tracked files, ``.venv`` linked, ``.venv/bin`` first on PATH), inside this
suite's loopback-only network namespace, and must exit 0. An HTML comment on the line before the
fence gives the test options (shell words):

    <!-- doc-test: until="ready:" timeout=60 -->                runs until stopped: SIGINT once the
                                                                 output shows the text; exit 0 after it
    <!-- doc-test: replace="--minutes 60" with="--minutes 0.05" -->   a long run bounded: the test runs
                                                                 the command with OLD replaced by NEW
    <!-- doc-test: by=test_live.py -->                          run (as written, parsed from the doc
                                                                 with ``doc_block``) by that test file,
                                                                 which checks more than exit codes
    <!-- doc-test: fixture=s3 -->                              the block's commands run with a server
                                                                 of FIXTURES on loopback, its address
                                                                 in the environment (S3_ENDPOINT_URL)

``make test`` is this suite itself: it is not run again, ``make -n test`` must show it running
pytest over test/. Every other code block needs a tag (``text``, ``python``, ``yaml``…), and an
indented code block is refused: a command can only be shown in a way this test runs.
"""
from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "doc").glob("*.md"))]
SUITE = "make test"
OPTIONS = {"until", "timeout", "replace", "with", "by", "fixture"}
SHELL_TAGS = {"sh", "bash", "shell", "console", "zsh", "shell-session"}
FENCE = re.compile(r"^(```+|~~~+)(.*)$")
ANNOTATION = re.compile(r"^<!--\s*doc-test:(.*?)-->\s*$")


@dataclass
class Block:
    doc: str
    line: int                     # 1-based line of the opening fence
    commands: list[str]
    options: dict = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def scan(doc: str, text: str) -> tuple[list[Block], list[str]]:
    """The ``sh`` blocks of a Markdown text, and the problems: untagged or indented code blocks,
    shell blocks under another tag, bad annotations."""
    lines = text.split("\n")
    blocks, problems = [], []
    i, in_list = 0, False
    while i < len(lines):
        line = lines[i]
        m = FENCE.match(line)
        if m:
            fence, tag = m.group(1), m.group(2).strip().split(" ")[0]
            j = i + 1
            while j < len(lines) and not lines[j].startswith(fence):
                j += 1
            body = lines[i + 1:j]
            ann = ANNOTATION.match(lines[i - 1]) if i > 0 else None
            if not tag:
                problems.append(f"{doc}:{i + 1}: code block without a tag (sh to run it, text if it is no command)")
            elif tag in SHELL_TAGS and tag != "sh":
                problems.append(f"{doc}:{i + 1}: shell block tagged '{tag}': tag it sh (then this test runs it)")
            elif tag == "sh":
                try:
                    options = parse_options(ann.group(1)) if ann else {}
                    blocks.append(Block(doc, i + 1, commands_of(body), options))
                except ValueError as exc:
                    problems.append(f"{doc}:{i}: {exc}")
            elif ann:
                problems.append(f"{doc}:{i}: doc-test options on a block that is not sh")
            i = j + 1
            continue
        stripped = line.strip()
        if re.match(r"^(\s*)([-*+]|\d+[.)])\s", line):
            in_list = True
        elif not stripped:
            pass
        elif not line.startswith(" "):
            in_list = False
        if (line.startswith("    ") and stripped and not in_list and i > 0 and not lines[i - 1].strip()):
            problems.append(f"{doc}:{i + 1}: indented code block: use a fenced block (sh to run it, text if "
                            f"it is no command)")
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                i += 1
            continue
        i += 1
    return blocks, problems


def parse_options(text: str) -> dict:
    options = {}
    for word in shlex.split(text):
        key, sep, value = word.partition("=")
        if not sep or key not in OPTIONS:
            raise ValueError(f"doc-test option {word!r}: expected one of {sorted(OPTIONS)} as key=value")
        options[key] = value
    if ("replace" in options) != ("with" in options):
        raise ValueError("doc-test: replace= and with= go together")
    if "timeout" in options:
        float(options["timeout"])
    if "fixture" in options and options["fixture"] not in FIXTURES:
        raise ValueError(f"doc-test: fixture={options['fixture']!r}: expected one of {sorted(FIXTURES)}")
    if "by" in options and len(options) > 1:
        raise ValueError("doc-test: by= stands alone (the test named runs the block its own way)")
    return options


def commands_of(body: list[str]) -> list[str]:
    """Commands of a block: comment lines dropped, ``\\`` continuations joined."""
    commands, current = [], ""
    for line in body:
        if not current and (not line.strip() or line.lstrip().startswith("#")):
            continue
        current += line + "\n"
        if not line.rstrip().endswith("\\"):
            commands.append(current.rstrip("\n"))
            current = ""
    if current:
        commands.append(current.rstrip("\n"))
    return commands


@contextlib.contextmanager
def s3_fixture():
    """moto's S3 server on 127.0.0.1 with dummy AWS credentials: the environment of the commands."""
    from object_storage import AWS_UNSET, aws_test_env, moto_server
    with tempfile.TemporaryDirectory(prefix="doc_s3_") as home, moto_server() as endpoint:
        yield {**aws_test_env(Path(home)), "S3_ENDPOINT_URL": endpoint}, AWS_UNSET


FIXTURES = {"s3": s3_fixture}       # name -> context manager yielding (environment to add, names to unset)


def all_blocks():
    blocks, problems = [], []
    for doc in DOCS:
        b, p = scan(doc, (ROOT / doc).read_text(encoding="utf-8"))
        blocks += b
        problems += p
    return blocks, problems


BLOCKS, PROBLEMS = all_blocks()
RUN_HERE = [b for b in BLOCKS if "by" not in b.options]    # the others: by the test file they name


def doc_block(doc: str, contains: str) -> Block:
    """The one sh block of ``doc`` (e.g. "doc/sim.md") that has a command containing ``contains`` —
    for a test named in the block's ``by=`` that runs the commands as written."""
    found = [b for b in BLOCKS if b.doc == doc and any(contains in c for c in b.commands)]
    assert len(found) == 1, f"{doc}: {len(found)} sh blocks with a command containing {contains!r}"
    return found[0]


# ---- the scanner ------------------------------------------------------------------------------------
def test_every_command_shown_in_the_docs_is_in_a_block_this_test_runs():
    assert not PROBLEMS, "\n".join(PROBLEMS)
    assert BLOCKS, "no sh block found"
    for block in BLOCKS:
        assert block.commands, f"{block.id}: an sh block without a command"
        if "replace" in block.options:
            assert any(block.options["replace"] in c for c in block.commands), \
                f"{block.id}: replace={block.options['replace']!r} occurs in no command"
        if "by" in block.options:
            runner = ROOT / "test" / block.options["by"]
            assert runner.is_file() and "doc_block(" in runner.read_text(), \
                f"{block.id}: by={block.options['by']}: no such test file, or it reads no doc block"


def test_by_names_the_test_that_runs_a_block_and_stands_alone():
    assert parse_options("by=test_live.py") == {"by": "test_live.py"}
    with pytest.raises(ValueError):
        parse_options("by=test_live.py until=ready")
    assert all("by" not in b.options for b in RUN_HERE)


def test_a_fixture_is_one_this_test_has():
    assert parse_options("fixture=s3 timeout=60") == {"fixture": "s3", "timeout": "60"}
    with pytest.raises(ValueError, match="fixture='ftp'"):
        parse_options("fixture=ftp")


def test_the_s3_fixture_serves_on_loopback_and_stops():
    import urllib.error
    import urllib.request
    with s3_fixture() as (env, unset):
        url = env["S3_ENDPOINT_URL"]
        assert url.startswith("http://127.0.0.1:") and env["AWS_EC2_METADATA_DISABLED"] == "true"
        assert "AWS_PROFILE" in unset
        urllib.request.urlopen(f"{url}/moto-api/").close()             # it answers
    with pytest.raises(urllib.error.URLError):                         # and is gone after
        urllib.request.urlopen(f"{url}/moto-api/", timeout=30)


def test_the_scanner_finds_what_it_must():
    text = "\n".join([
        "intro", "", "    ledyn_tables bags/x", "", "```", "make demo", "```", "", "```bash", "ls", "```",
        "", "- a list", "", "    continued list text", "", "<!-- doc-test: until=ready timeout=5 -->",
        "```sh", "# a comment", "echo a \\", "  b", "echo c  # trailing", "```", "",
        "<!-- doc-test: bogus=1 -->", "```sh", "echo d", "```", "```text", "recorder TOPIC...", "```"])
    blocks, problems = scan("x.md", text)
    assert [p.split(":")[1] for p in problems] == ["3", "5", "9", "25"], problems
    assert len(blocks) == 1 and blocks[0].line == 18
    assert blocks[0].commands == ["echo a \\\n  b", "echo c  # trailing"]
    assert blocks[0].options == {"until": "ready", "timeout": "5"}


# ---- running the blocks --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A copy of the repository's tracked files (as they are in the work tree), .venv linked."""
    dst = tmp_path_factory.mktemp("doc_commands") / "repo"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        if (ROOT / name).is_file():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dst / name)
    # The docs say .venv/bin/...: in the copy that is the suite's own venv (make test: .venv-test, which
    # holds every extra a documented command may use, the fleet's and duckdb too).
    venv = Path(sys.prefix) if sys.prefix != sys.base_prefix else ROOT / ".venv"
    (dst / ".venv").symlink_to(venv)
    if subprocess.run(["make", "-q", "venv"], cwd=dst).returncode != 0:     # make demo would rebuild it
        pytest.fail(f"{venv} is missing or older than requirements/*.lock, setup.py, ...: run make venv-test "
                    "(make test does)")
    return dst


def run_command(command: str, cwd: Path, until: str | None, timeout: float,
                extra_env: tuple[dict, tuple] = ({}, ())) -> tuple[int, str]:
    env = dict(os.environ, PATH=f"{cwd / '.venv' / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    add, unset = extra_env
    env = {k: v for k, v in {**env, **add}.items() if k not in unset}
    proc = subprocess.Popen(["bash", "-c", command], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, errors="replace", start_new_session=True)
    out, seen = [], threading.Event()

    def read():
        for line in proc.stdout:
            out.append(line)
            if until is not None and until in line:
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if seen.wait(0.2):
                os.killpg(proc.pid, signal.SIGINT)
                proc.wait(timeout=60)
                break
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            reader.join(5)
            return -1, "".join(out) + f"\n[doc-test: no exit within {timeout} s]"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reader.join(10)
    text = "".join(out)
    if until is not None and not seen.is_set():
        return -2, text + f"\n[doc-test: exited before the output showed {until!r}]"
    return proc.returncode, text


def test_the_runner_reports_failures(tmp_path):
    assert run_command("exit 3", tmp_path, None, 30)[0] == 3
    assert run_command("echo hi", tmp_path, "ready", 30)[0] != 0                  # never showed it
    assert run_command("echo ready; sleep 60", tmp_path, "ready", 30)[0] != 0     # SIGINT kills it
    assert run_command("trap 'exit 0' INT; echo ready; sleep 60 & wait", tmp_path, "ready", 30)[0] == 0
    rc, out = run_command("sleep 60", tmp_path, None, 1)
    assert rc != 0 and "no exit within" in out


_RAN: dict[tuple, tuple[int, str]] = {}       # a command shown twice (README and doc/) runs once


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("block", RUN_HERE, ids=[b.id for b in RUN_HERE])
def test_doc_command_runs_as_written(block, scratch):
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        pytest.fail("the docs' commands start ROS processes: run this test inside scripts/netns-run (make test)")
    opts = block.options
    with FIXTURES[opts["fixture"]]() if "fixture" in opts else contextlib.nullcontext(({}, ())) as extra_env:
        run_block(block, scratch, extra_env)


def run_block(block, scratch, extra_env) -> None:
    opts = block.options
    for command in block.commands:
        if shlex.split(command, comments=True) == SUITE.split():
            dry = subprocess.run(["make", "-n", "test"], cwd=scratch, capture_output=True, text=True, timeout=60)
            assert dry.returncode == 0 and re.search(r"-m pytest .*\btest\s*$", dry.stdout, re.M), dry.stdout
            continue
        run = command.replace(opts["replace"], opts["with"]) if "replace" in opts else command
        key = (tuple(shlex.split(run, comments=True)), opts.get("until"))
        if key not in _RAN:
            _RAN[key] = run_command(run, scratch, opts.get("until"), float(opts.get("timeout", 600)), extra_env)
        rc, out = _RAN[key]
        assert rc == 0, f"{block.id}: `{run}` exited {rc}:\n{out[-4000:]}"
        assert "Traceback" not in out, f"{block.id}: `{run}`:\n{out[-4000:]}"
