"""The packages read top-down: no import cycle, and each imports only the layers below it.

Every module's imports are read with :mod:`ast` (function-level imports included: a lazy
import is still a dependency), collapsed to packages and checked against the layering the
README describes:

- top level: ``contract`` < ``sim`` < ``actuator_agent`` < ``supervisor``, and ``logs`` on
  ``contract`` only;
- inside ``actuator_agent``: ``clock`` < ``hysteresis`` < ``model`` < ``control`` / ``daq`` <
  ``runtime`` / ``lab`` < ``cli`` (a layer imports only layers strictly below it, so siblings
  do not import each other).

The checker itself is tested on synthetic graphs and on a synthetic source tree, so a cycle
or a layering violation cannot pass unnoticed.
"""

from __future__ import annotations

import ast
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TOP = ("contract", "sim", "logs", "actuator_agent", "supervisor")

#: a package may import only packages of a strictly lower rank (and itself)
TOP_RANK = {"contract": 0, "sim": 1, "logs": 1, "actuator_agent": 2, "supervisor": 3}
#: what ``logs`` may import beyond the rank rule: only the contract
LOGS_MAY_IMPORT = {"contract"}
#: ``actuator_agent`` subpackages / top modules (``""`` is the package's own ``__init__``)
AGENT_RANK = {
    "": 0,
    "_lazy": 0,
    "_jit": 0,
    "clock": 0,
    "hysteresis": 1,
    "model": 2,
    "control": 3,
    "daq": 3,
    "runtime": 4,
    "lab": 4,
    "cli": 5,
}


# ------------------------------------------------------------------ the checker


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def module_imports(root: Path, packages: Iterable[str]) -> dict[str, set[str]]:
    """``module -> the absolute module names it imports`` for every ``.py`` under the given
    top-level packages of ``root`` (relative imports resolved)."""
    out: dict[str, set[str]] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            mod = module_name(root, path)
            is_pkg = path.name == "__init__.py"
            names: set[str] = set()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
                if isinstance(node, ast.Import):
                    names.update(a.name for a in node.names)
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = mod.split(".")
                        base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                        head = ".".join(base + ([node.module] if node.module else []))
                    else:
                        head = node.module or ""
                    names.add(head)
                    # ``from pkg import sub`` may name a submodule: count it as pkg.sub
                    names.update(f"{head}.{a.name}" for a in node.names if a.name != "*")
            out[mod] = names
    return out


def collapse(
    imports: Mapping[str, set[str]], group: Callable[[str], str | None], known: set[str]
) -> dict[str, set[str]]:
    """The graph between groups: ``group(module)`` names a module's group (None: ignore)."""
    g: dict[str, set[str]] = {k: set() for k in known}
    for mod, names in imports.items():
        a = group(mod)
        if a is None:
            continue
        for n in names:
            b = group(n)
            if b is not None and b != a and b in known:
                g[a].add(b)
    return g


def find_cycle(graph: Mapping[str, Iterable[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None when it is acyclic."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return [*stack[stack.index(m) :], m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def rank_violations(graph: Mapping[str, set[str]], rank: Mapping[str, int]) -> list[str]:
    """Edges ``a -> b`` where ``b`` is not strictly below ``a``."""
    return sorted(
        f"{a} -> {b}"
        for a, bs in graph.items()
        for b in bs
        if a in rank and b in rank and rank[b] >= rank[a]
    )


def top_group(name: str) -> str | None:
    head = name.split(".")[0]
    return head if head in TOP else None


def agent_group(name: str) -> str | None:
    parts = name.split(".")
    if parts[0] != "actuator_agent":
        return None
    return parts[1] if len(parts) > 1 else ""


# ------------------------------------------------------------------ the project


@pytest.fixture(scope="module")
def imports() -> dict[str, set[str]]:
    return module_imports(REPO, TOP)


@pytest.fixture(scope="module")
def top_graph(imports) -> dict[str, set[str]]:
    return collapse(imports, top_group, set(TOP))


def test_every_package_was_read(imports):
    for pkg in TOP:
        assert sum(1 for m in imports if m.split(".")[0] == pkg) >= 5, pkg
    assert "contract.wire" in imports and "actuator_agent.runtime.node" in imports


def test_no_cycle_between_top_level_packages(top_graph):
    assert find_cycle(top_graph) is None


def test_top_level_layering(top_graph):
    assert rank_violations(top_graph, TOP_RANK) == []
    assert top_graph["contract"] == set()  # the bottom: imports no other package
    assert top_graph["logs"] <= LOGS_MAY_IMPORT
    assert not top_graph["sim"] & {"actuator_agent", "supervisor", "logs"}
    # and the graph is the one the README describes (a new edge is a deliberate change)
    assert top_graph["actuator_agent"] == {"contract", "sim"}
    assert top_graph["supervisor"] >= {"contract", "actuator_agent"}


def test_actuator_agent_layering(imports):
    known = set(AGENT_RANK)
    found = {agent_group(m) for m in imports if agent_group(m) is not None}
    assert found <= known, f"new actuator_agent part(s) {found - known}: give them a layer"
    g = collapse(imports, agent_group, known)
    assert find_cycle(g) is None
    assert rank_violations(g, AGENT_RANK) == []
    for low in ("hysteresis", "model", "control"):
        assert not g[low] & {"runtime", "lab", "cli"}, low


def test_only_lab_and_the_cli_reach_the_lab_tools(imports):
    """The offline thesis tools are the top of the agent: nothing below uses them."""
    users = {
        agent_group(m)
        for m, names in imports.items()
        if any(n.startswith("actuator_agent.lab") for n in names)
    }
    assert users <= {"lab", "cli"}


# ------------------------------------------------------------------ the checker can fail


def test_find_cycle_on_synthetic_graphs():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None  # diamond
    cyc = find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}})
    assert cyc is not None and cyc[0] == cyc[-1] and set(cyc) == {"a", "b", "c"}
    assert find_cycle({"a": {"a"}}) == ["a", "a"]
    cyc = find_cycle({"x": {"y"}, "y": set(), "p": {"q"}, "q": {"r"}, "r": {"q"}})
    assert cyc is not None and set(cyc) == {"q", "r"}


def test_rank_violations_on_a_synthetic_graph():
    rank = {"low": 0, "mid": 1, "mid2": 1, "top": 2}
    ok = {"top": {"mid", "low"}, "mid": {"low"}, "mid2": {"low"}, "low": set()}
    assert rank_violations(ok, rank) == []
    bad = {"low": {"top"}, "mid": {"mid2"}, "top": set(), "mid2": set()}
    assert rank_violations(bad, rank) == ["low -> top", "mid -> mid2"]


def test_checker_finds_a_cycle_in_a_synthetic_tree(tmp_path):
    """Two packages importing each other, one through a function-level relative import."""
    (tmp_path / "alpha").mkdir()
    (tmp_path / "alpha" / "__init__.py").write_text("")
    (tmp_path / "alpha" / "a.py").write_text("from beta.b import thing\n")
    (tmp_path / "beta").mkdir()
    (tmp_path / "beta" / "__init__.py").write_text("")
    (tmp_path / "beta" / "b.py").write_text(
        "def f():\n    from .c import g\n    return g\nthing = 1\n"
    )
    (tmp_path / "beta" / "c.py").write_text("import alpha.a\ng = 2\n")
    imp = module_imports(tmp_path, ["alpha", "beta"])
    assert "beta.c" in imp["beta.b"]  # the relative import resolved
    g = collapse(imp, lambda n: n.split(".")[0] if n.split(".")[0] in ("alpha", "beta") else None,
                 {"alpha", "beta"})  # fmt: skip
    assert g == {"alpha": {"beta"}, "beta": {"alpha"}}
    assert set(find_cycle(g)) == {"alpha", "beta"}
    assert rank_violations(g, {"alpha": 0, "beta": 1}) == ["alpha -> beta"]
