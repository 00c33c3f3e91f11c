"""Every import circle among the modules of swarmlight/ and services/, module by module (grimp's graph: every import
statement, those inside functions too). import-linter's contracts see circles between layers and between services,
not inside one layer or one service; this sees them all. Exit 1 and one line a circle when there is any.

    .venv/bin/python tools/import_cycles.py [TREE]      # TREE: a checkout (default: this one)
"""
from __future__ import annotations

import sys
from pathlib import Path


def circles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []

    def visit(m: str) -> tuple[str, object]:
        index[m] = low[m] = len(index)
        stack.append(m)
        on.add(m)
        return m, iter(sorted(graph.find_modules_directly_imported_by(m)))

    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [visit(root)]
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    work.append(visit(w))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return out


def main(argv: list[str]) -> int:
    tree = Path(argv[0] if argv else Path(__file__).resolve().parent.parent).resolve()
    sys.path.insert(0, str(tree))          # before any other copy of the packages
    import grimp
    graph = grimp.build_graph("swarmlight", "services", cache_dir=None)
    found = circles(graph)
    for c in found:
        print("import circle: " + " <-> ".join(c))
    print(f"{len(graph.modules)} modules, {len(found)} import circles")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
