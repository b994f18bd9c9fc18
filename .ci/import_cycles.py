#!/usr/bin/env python3
"""Import circles between the library's files: every `crate::` and `super::` path in src/ (use
lines and paths in code alike) becomes an edge from its file to the file that defines what it
names; a name a `mod.rs` re-exports (`pub use x::{A, B}`) resolves to the file it comes from.
Prints the file graph's cycles and exits 1 if there is one; with --edges, prints every edge.

    python3 .ci/import_cycles.py [--edges]
"""

import re
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parent.parent / "src"
PATH = re.compile(r"\b(crate|super)((?:::\w+)+)(?:::\{([^}]*)\})?")


def module_of(file):
    parts = list(file.relative_to(SRC).with_suffix("").parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return parts


def file_of(module):
    base = SRC.joinpath(*module) if module else SRC
    for f in (base.with_suffix(".rs"), base / "mod.rs"):
        if f.is_file():
            return f
    return SRC / "lib.rs" if not module else None


def code_of(text):
    # Comments and strings say things; they import nothing.
    text = re.sub(r"//[^\n]*", "", text)
    return re.sub(r'"(?:\\.|[^"\\])*"', '""', text)


def reexports(mod_file):
    """Names a mod.rs re-exports, by name: the module path (relative to it) they come from."""
    names = {}
    for m in re.finditer(r"pub use (\w+)::(?:\{([^}]*)\}|(\w+))", code_of(mod_file.read_text())):
        for name in (m.group(2) or m.group(3)).split(","):
            name = name.strip().split(" as ")[-1].strip()
            if name:
                names[name] = m.group(1)
    return names


def resolve(module, names):
    """The file a path names: the deepest module that is a file, through re-exports."""
    for depth in range(len(module), -1, -1):
        f = file_of(module[:depth])
        if f is None:
            continue
        rest = module[depth:]
        if rest and f.name in ("mod.rs", "lib.rs"):
            via = reexports(f).get(rest[0])
            if via is not None:
                return resolve(module[:depth] + [via] + rest, names)
        return f
    return None


def edges():
    out = {}
    for f in sorted(SRC.rglob("*.rs")):
        here = module_of(f)
        parent = here if f.name == "mod.rs" else here[:-1]
        targets = set()
        for m in PATH.finditer(code_of(f.read_text())):
            root = [] if m.group(1) == "crate" else parent[:-1] if f.name == "mod.rs" else parent
            if m.group(1) == "super" and f.name == "mod.rs":
                root = here[:-1]
            path = root + [p for p in m.group(2).split("::") if p]
            groups = [g.strip().split("::")[0] for g in (m.group(3) or "").split(",") if g.strip()]
            for tail in groups or [None]:
                t = resolve(path + ([tail] if tail and tail != "self" else []), None)
                if t is not None and t != f:
                    targets.add(t)
        out[f] = targets
    return out


def cycles(graph):
    found, index, low, stack, on, n = [], {}, {}, [], set(), [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(component)

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            visit(v)
    return found


def main():
    graph = edges()
    rel = lambda f: str(f.relative_to(SRC.parent))
    if "--edges" in sys.argv:
        for f, ts in graph.items():
            for t in sorted(ts):
                print(f"{rel(f)} -> {rel(t)}")
    found = cycles(graph)
    for c in found:
        print("import circle: " + " <-> ".join(sorted(rel(f) for f in c)))
    files = len(graph)
    links = sum(len(t) for t in graph.values())
    print(f"{files} files, {links} file-to-file imports, {len(found)} circles")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
