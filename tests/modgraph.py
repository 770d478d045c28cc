#!/usr/bin/env python3
"""Print the module dependency graph of one crate's src folder and its cycles.

Counts `use crate::...` (including grouped `use crate::{a, b::c}`), any `crate::x::` /
`crate::X` path in code, and `super::` paths in nested modules (`mod tests`, inline
`mod stream`), resolved to the top-level module they name. Items re-exported from
`lib.rs` (`crate::Agent`) resolve to the module that defines them. Comments (including
doc comments and their intra-doc links) are ignored. Exit status 1 if there is a cycle.

Usage: python3 tests/modgraph.py SRC_DIR   (e.g. crates/agent/src; tests/module_graph.rs runs it)
"""

import os
import re
import sys

if len(sys.argv) != 2 or sys.argv[1] in ("-h", "--help"):
    sys.exit("usage: modgraph.py SRC_DIR  (e.g. crates/agent/src): prints the module graph and its cycles")
SRC = sys.argv[1]


def strip_comments(text):
    out, i, n = [], 0, len(text)
    while i < n:
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            i = n if j < 0 else j + 2
        elif text[i] == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append('""')
            i = j + 1
        else:
            out.append(text[i])
            i += 1
    return "".join(out)


def modules():
    """Top-level module -> its code; files of submodules (`learner/state.rs`) count as
    part of the top-level module they sit under (their `super::` is inside it)."""
    mods = {}
    for dirpath, _, files in sorted(os.walk(SRC)):
        for name in sorted(files):
            if not name.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(dirpath, name), SRC)
            if rel == "lib.rs":
                continue
            top = rel.split(os.sep)[0]
            top = top[:-3] if top.endswith(".rs") else top
            with open(os.path.join(dirpath, name)) as f:
                mods[top] = mods.get(top, "") + "\n" + strip_comments(f.read())
    return mods


def root_reexports():
    """`pub use m::{A, B}` in lib.rs: item name -> module."""
    with open(os.path.join(SRC, "lib.rs")) as f:
        lib = strip_comments(f.read())
    table = {}
    for m in re.finditer(r"pub\s+use\s+(\w+)::(\{[^}]*\}|\w+)\s*;", lib):
        for item in re.findall(r"\w+", m.group(2)):
            table[item] = m.group(1)
    return table


def expand_use_tree(tree):
    """'{a, b::{c, d}, e::f}' -> first path segments ['a', 'b', 'e']."""
    tree = tree.strip()
    if not tree.startswith("{"):
        return [re.match(r"\w+", tree).group(0)] if re.match(r"\w+", tree) else []
    firsts, depth, cur = [], 0, ""
    for ch in tree[1:-1] + ",":
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        if ch == "," and depth == 0:
            m = re.match(r"\s*(\w+)", cur)
            if m:
                firsts.append(m.group(1))
            cur = ""
        else:
            cur += ch
    return firsts


def deps_of(mod, text, mods, reexports):
    found = set()

    def add(seg):
        target = seg if seg in mods else reexports.get(seg)
        if target and target != mod:
            found.add(target)

    # grouped `use crate::{...};`
    for m in re.finditer(r"\bcrate::(\{[^;]*\})\s*;", text):
        for seg in expand_use_tree(m.group(1)):
            add(seg)
    # any `crate::seg` path
    for m in re.finditer(r"\bcrate::(\w+)", text):
        add(m.group(1))
    # `super::x` inside a nested module (`mod tests`, `learner/state.rs`) names an item of
    # the top-level module itself (no edge); `super::super::x` may name a sibling
    for m in re.finditer(r"\bsuper::super::(\w+)", text):
        add(m.group(1))
    return found


def cycles(graph):
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
                sccs.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sccs


def main():
    mods = modules()
    reexports = root_reexports()
    graph = {m: deps_of(m, t, mods, reexports) for m, t in mods.items()}
    print(f"module dependency graph ({SRC}, tests included):")
    for m in sorted(graph):
        print(f"  {m:10} -> {', '.join(sorted(graph[m])) or '(leaf)'}")
    sccs = cycles(graph)
    pairs = sorted((a, b) for a in graph for b in graph[a] if a < b and a in graph[b])
    for a, b in pairs:
        print(f"  2-cycle: {a} <-> {b}")
    if sccs:
        for c in sccs:
            print(f"CYCLE (strongly connected): {' , '.join(c)}")
        return 1
    print("no cycles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
