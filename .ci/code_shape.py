#!/usr/bin/env python3
"""The shape of the code, for reviews: the longest functions (lines from `fn` to its closing
brace), the structs with the most fields, and the share of comment lines per folder (of the
non-blank lines; tests included, as they are part of each file).

    python3 .ci/code_shape.py [ROOT]      (ROOT: a checkout, default this one)
"""

import re
import sys
from collections import defaultdict
from pathlib import Path

root = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent)
files = sorted((root / "src").rglob("*.rs"))
FN = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?(?:async\s+)?(?:const\s+)?fn\s+(\w+)")
STRUCT = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?struct\s+(\w+)[^;(]*\{\s*$")
FIELD = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?\w+\s*:")


def closing(lines, start):
    """The line where the brace opened at or after `start` closes."""
    depth, opened = 0, False
    for i in range(start, len(lines)):
        code = re.sub(r'"(?:\\.|[^"\\])*"', '""', lines[i].split("//")[0])
        for ch in code:
            if ch == "{":
                depth, opened = depth + 1, True
            elif ch == "}":
                depth -= 1
        if opened and depth <= 0:
            return i
        if not opened and code.rstrip().endswith(";"):
            return i
    return len(lines) - 1


functions, structs = [], []
comments, code = defaultdict(int), defaultdict(int)
for f in files:
    lines = f.read_text().split("\n")
    rel = f.relative_to(root)
    folder = str(rel.parent)
    for i, line in enumerate(lines):
        s = line.strip()
        if s:
            if s.startswith("//"):
                comments[folder] += 1
            else:
                code[folder] += 1
        m = FN.match(line)
        if m:
            functions.append((closing(lines, i) - i + 1, f"{rel}:{i + 1} {m.group(1)}"))
        m = STRUCT.match(line)
        if m:
            end = closing(lines, i)
            depth, n = 0, 0
            for body in lines[i + 1 : end]:
                if depth == 0 and FIELD.match(body) and not body.strip().startswith("//"):
                    n += 1
                depth += body.count("{") + body.count("(") - body.count("}") - body.count(")")
            structs.append((n, f"{rel}:{i + 1} {m.group(1)}"))

print("longest functions (lines):")
for n, what in sorted(functions, reverse=True)[:12]:
    print(f"  {n:4d}  {what}")
print("structs with the most fields:")
for n, what in sorted(structs, reverse=True)[:10]:
    print(f"  {n:4d}  {what}")
print("comment lines per folder (share of non-blank lines):")
for folder in sorted(set(comments) | set(code)):
    total = comments[folder] + code[folder]
    print(f"  {100 * comments[folder] / max(total, 1):5.1f} %  {folder} ({total} lines)")
