"""The commands of docs/DEPLOY.md and README.md, as an operator would paste them, are
parsed by the programs they name (issue 29: the docs had drifted: a `zenoh get -k` that
needs `-s`, a `subscribe` printing base64, task and control keys no one listens on, a
`put` without `--connect` that went nowhere). Each `cobra` and `deploy/local.py` line
must parse; every flag of a `python -m …`/`deploy/*.py` line must be one the program
takes; every `zenoh` line must connect, print text, and name a key a fleet process
listens on, serves or publishes."""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import re
import shlex
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from fleet.keys import ANY, Keys

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "docs" / "DEPLOY.md", ROOT / "README.md")
MODELS = {
    "agents": ("agents.process", "AgentProcessConfig"),
    "simulator.world": ("simulator.world", "WorldConfig"),
    "simulator.monitor": ("simulator.monitor", "MonitorConfig"),
    "deploy.dispatcher": ("deploy.dispatcher", "DispatcherConfig"),
}
HELP_ONLY = {  # parsers built inside main(): their --help must list every flag used
    "deploy.router": "deploy.router",
    "deploy/netns.py": "deploy.netns",
    "deploy/chaos.py": "deploy.chaos",
}


def doc_commands() -> Iterator[tuple[str, str]]:
    """``(where, command)`` for every shell line of the docs' code blocks (continuations
    joined) and every inline ``cobra …`` span of their prose."""
    for doc in DOCS:
        text = doc.read_text()
        for m in re.finditer(r"```(\w*)\n(.*?)```", text, re.S):
            if m.group(1) not in ("", "bash", "sh", "shell"):
                continue
            for line in re.sub(r"\\\n\s*", " ", m.group(2)).splitlines():
                if line.strip() and not line.lstrip().startswith("#"):
                    yield f"{doc.name}: {line.strip()}", line.strip()
        prose = re.sub(r"```.*?```", "", text, flags=re.S).replace("\n", " ")
        for span in re.findall(r"`(cobra [^`]+)`", prose):  # mentions: options may lack
            if "…" not in span and not any("/" in w for w in span.split()[:3]):
                yield f"{doc.name}: `{span}`", f"{span} ..."


def words(command: str) -> tuple[list[str], bool]:
    """The argument vector of a documented command (environment assignments, trailing
    ``&``, optional ``[...]`` parts dropped; ``$VARS`` given a value) and whether it is
    a template (``...`` stands for the options it leaves out)."""
    argv = shlex.split(command, comments=True)
    while argv and re.fullmatch(r"[A-Z_]+=\S*", argv[0]):
        argv.pop(0)
    if argv and argv[-1] == "&":
        argv.pop()
    out, depth = [], 0
    for w in argv:
        depth += w.startswith("[")
        if depth == 0:
            out.append("1" if w.startswith("$") else w)
        depth -= w.endswith("]")
    template = any(w in ("...", "…") for w in out)
    return [w for w in out if w not in ("...", "…")], template


def parsed(parse: Callable[[list[str]], object], argv: list[str], template: bool) -> str:
    """Empty if ``parse(argv)`` takes it, else argparse's complaint (a template may leave
    out required options, nothing else)."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parse(argv)
    except SystemExit as exc:
        said = err.getvalue().strip().splitlines()
        if exc.code in (0, None) or (template and "arguments are required" in said[-1]):
            return ""
        return said[-1] if said else f"exit {exc.code}"
    return ""


def zenoh_problem(argv: list[str]) -> str:
    """What is wrong with a documented ``zenoh`` command line (empty if nothing)."""
    if "--connect" not in argv:
        return "no --connect: the zenoh client scouts by multicast, which our routers turn off"
    verb = next(w for w in argv[1:] if w in ("put", "get", "subscribe", "delete", "info",
                                              "network", "scout", "liveliness"))  # fmt: skip
    rest = argv[argv.index(verb) + 1 :]
    if verb in ("get", "subscribe"):
        decoder = rest[rest.index("--decoder") + 1] if "--decoder" in rest else "base64"
        if decoder not in ("text", "json"):
            return f"{verb} without --decoder text prints base64"
    flag = {"get": "-s", "put": "-k", "subscribe": "-k"}.get(verb)
    if flag is None:
        return ""
    if flag not in rest:
        return f"zenoh {verb} takes its key as {flag}"
    key = rest[rest.index(flag) + 1]
    k = Keys(key.split("/")[1])
    ends = {
        "put": [k.task(ANY), k.world_control, k.roster, k.control],  # someone subscribes
        "get": [k.status(ANY), k.all_task_status, k.task(ANY)],  # someone serves
        "subscribe": [k.all_events, k.alerts, k.poses, k.all_progress, k.all_trajectories],
    }[verb]
    if not any(zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(e)) for e in ends):
        return f"no fleet process listens on, serves or publishes {key}"
    return ""


@functools.cache
def cobra_parser() -> argparse.ArgumentParser:
    """``cobra``'s parser, built once."""
    from cobra_cli.main import build_parser

    return build_parser()


def problem(command: str) -> str | None:
    """What is wrong with a documented command (empty if nothing; None: not ours to check)."""
    argv, template = words(command)
    if not argv:
        return None
    if argv[0] == "cobra":
        return parsed(cobra_parser().parse_args, argv[1:], template)
    if argv[0] == "zenoh":
        return zenoh_problem(argv)
    if argv[0] != "python" or len(argv) < 2:
        return None
    prog, rest = (argv[2], argv[3:]) if argv[1] == "-m" else (argv[1], argv[2:])
    if prog == "deploy/local.py":
        from deploy.local import parse

        if "ros2" in rest:
            from ros2_edge.ros import missing

            if missing() is not None:
                return None
        return parsed(parse, rest, template)
    if prog in MODELS:
        import importlib

        from fleet.cli import add_model_args

        module, name = MODELS[prog]
        p = argparse.ArgumentParser(prog=prog)
        add_model_args(p, getattr(importlib.import_module(module), name))
        return parsed(p.parse_args, rest, template)
    if prog in HELP_ONLY:
        import importlib

        if "--" in rest:  # netns exec HOST -- COMMAND: the command is checked too
            inner = problem(shlex.join(rest[rest.index("--") + 1 :]))
            rest = rest[: rest.index("--")]
            if inner:
                return inner
        main = importlib.import_module(HELP_ONLY[prog]).main
        head = [w for w in rest[:1] if not w.startswith("-")]  # a subcommand
        out = io.StringIO()
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
            main([*head, "--help"])
        unknown = [w.split("=")[0] for w in rest if w.startswith("--")]
        unknown = [w for w in unknown if w not in out.getvalue()]
        return f"{prog} takes no {', '.join(unknown)}" if unknown else ""
    return None


def test_every_documented_command_parses() -> None:
    checked, bad = 0, []
    for where, command in doc_commands():
        why = problem(command)
        if why is None:
            continue
        checked += 1
        if why:
            bad.append(f"{where}\n    -> {why}")
    assert not bad, "\n".join(bad)
    assert checked >= 40, checked  # the docs' commands were found, not skipped


@pytest.mark.parametrize(
    ("line", "why"),
    [
        ("zenoh --connect tcp/h:7447 get -k cobra/demo/robots/r3/status", "base64"),
        ("zenoh --connect tcp/h:7447 get --decoder text -k cobra/demo/robots/r3/status", "-s"),
        ("zenoh put -k cobra/demo/world/control -v '{}'", "--connect"),
        ("zenoh --connect tcp/h:7447 put -k cobra/demo/robots/r3/task -v '{}'", "listens"),
        ("cobra task put r3 E17 --if-busy maybe", "invalid choice"),
        ("python deploy/local.py --robots 5 --no-dispach", "unrecognized"),
        ("python -m agents --id r7 --env warehouse --start E1 --genesys", "unrecognized"),
        ("python -m deploy.router --listen tcp/0.0.0.0:7447 --linkto tcp/h:1", "--linkto"),
    ],
)
def test_the_check_catches_what_the_docs_had_wrong(line: str, why: str) -> None:
    assert why in (problem(line) or "missed"), problem(line)
