"""The import graph of the cbc_cli package, from the source (every import, at module level or
inside a function), and its cycles.

    python tools/import_graph.py [--dot FILE]      prints the cycles (none: exit 0), writes DOT
"""

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "cbc_cli"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def graph(top_level_only: bool = False) -> dict[str, set[str]]:
    """{module: modules of cbc_cli it imports}; a package's import of its own submodule for
    registration counts like any other."""
    modules = {module_name(p): p for p in ROOT.rglob("*.py")}
    edges = {m: set() for m in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        tree = ast.parse(path.read_text())
        nodes = tree.body if top_level_only else ast.walk(tree)
        for node in nodes:
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[:len(base) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                # `from pkg import sub` imports the submodule; the package counts only when a
                # name is taken from it (a parent package is imported for any submodule anyway)
                subs = [f"{mod}.{a.name}" for a in node.names]
                targets = subs + ([mod] if not all(t in modules for t in subs) else [])
            for t in targets:
                if t in modules and t != name:
                    edges[name].add(t)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def dot(edges) -> str:
    lines = ["digraph cbc_cli {", "  rankdir=LR; node [shape=box, fontsize=10];"]
    for a in sorted(edges):
        for b in sorted(edges[a]):
            lines.append(f'  "{a}" -> "{b}";')
    return "\n".join(lines + ["}"]) + "\n"


def main(argv):
    edges = graph()
    if "--dot" in argv:
        Path(argv[argv.index("--dot") + 1]).write_text(dot(edges))
    found = cycles(edges)
    for comp in found:
        print("cycle:", " <-> ".join(comp))
    print(f"{len(edges)} modules, {sum(map(len, edges.values()))} imports, {len(found)} cycle(s)")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
