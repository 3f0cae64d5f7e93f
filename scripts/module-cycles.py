#!/usr/bin/env python3
"""The import graph between kinectd's top-level modules (the folders and files directly
under src/), from the `crate::` paths in the code (comments left out), and its cycles.

    scripts/module-cycles.py                # the cycles; exit 1 when there is one
    scripts/module-cycles.py --graph        # every module and what it imports
    scripts/module-cycles.py --src DIR      # another source tree (the test plants a cycle)

A module's own files may refer to each other; layers only point down (docs/ARCHITECTURE.md),
so a cycle between two top-level modules means a type is in the wrong place.
"""
import os
import re
import sys

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
if "--src" in sys.argv:
    SRC = sys.argv[sys.argv.index("--src") + 1]


def top_level_modules():
    modules = {}
    for root, _, files in os.walk(SRC):
        for name in files:
            if not name.endswith(".rs"):
                continue
            path = os.path.join(root, name)
            parts = os.path.relpath(path, SRC).split(os.sep)
            module = parts[0][:-3] if len(parts) == 1 else parts[0]
            if module in ("main", "lib"):
                continue
            modules.setdefault(module, []).append(path)
    return modules


def without_comments(text):
    """The code without comments and without its unit tests (a module's tests may use the
    layers above it, as the integration tests do; clippy keeps them at the end)."""
    tests = re.search(r"^#\[cfg\(test\)\]\s*\nmod tests", text, flags=re.M)
    if tests:
        text = text[: tests.start()]
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return "\n".join(line.split("//")[0] if "//" in line else line for line in text.split("\n"))


def imports(modules):
    graph = {m: {} for m in modules}
    path = re.compile(r"crate::([a-z_][a-z0-9_]*)")
    group = re.compile(r"crate::\{([^;]*?)\}", re.S)
    for module, files in modules.items():
        for file in files:
            text = without_comments(open(file, encoding="utf-8").read())
            found = set(path.findall(text))
            for names in group.findall(text):
                found.update(re.findall(r"(?:^|[{,\s])([a-z_][a-z0-9_]*)(?=::|\s*[,}]|\s*$)", names))
            for other in found:
                if other in graph and other != module:
                    graph[module].setdefault(other, os.path.relpath(file, os.path.join(SRC, "..")))
    return graph


def cycles(graph):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def main():
    graph = imports(top_level_modules())
    if "--graph" in sys.argv:
        for module in sorted(graph):
            print(f"{module} -> {', '.join(sorted(graph[module])) or '(nothing)'}")
        return 0
    found = cycles(graph)
    for component in found:
        print(f"import cycle between: {', '.join(component)}")
        for module in component:
            for other in sorted(graph[module]):
                if other in component:
                    print(f"  {module} -> {other} (e.g. {graph[module][other]})")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
