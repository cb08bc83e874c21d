#!/usr/bin/env python3
"""Checks every example's G-code with an independent parser (gcodeparser) and a small
simulated run: no unknown words, every move inside the machine envelope and above the
floor given in the project file, feeds positive, the program ends with M5 and M2/M30."""
import pathlib
import re
import sys
import tomllib

from gcodeparser import parse_gcode_lines

KNOWN = {
    "G": {0, 1, 4, 17, 20, 21, 40, 49, 54, 61, 64, 80, 90, 91, 94},
    "M": {2, 3, 5, 8, 9, 30},
}
PARAMS = set("XYZFSPQ")

def check(gcode_path, project_path):
    project = tomllib.loads(project_path.read_text())
    mm = 25.4 if project["project"].get("units", "mm") == "inch" else 1.0
    m = project["machine"]
    env = [v * mm for v in m["envelope"]]
    floor = (m.get("floor") if m.get("floor") is not None else -m["stock"]["thickness"]) * mm
    text = gcode_path.read_text()
    # Comments are stripped before parsing: gcodeparser also reads G words inside a
    # parenthesised comment (the header says which G64/G61 blending the program uses).
    code = "\n".join(l.split("(")[0] for l in text.splitlines())
    lines = list(parse_gcode_lines(code, include_comments=False))
    assert lines, f"{gcode_path}: no G-code lines parsed"
    # Every line that is not a comment must come out of the parser: a line it skips is one
    # it did not understand.
    code_lines = [l for l in text.splitlines() if l.split("(")[0].strip()]
    words = sum(len(re.findall(r"[GM]\d+", l.split("(")[0])) for l in code_lines)
    assert len(lines) == words, f"{gcode_path}: the parser understood {len(lines)} of {words} commands"
    unit = 1.0
    pos = {"X": 0.0, "Y": 0.0, "Z": 0.0}
    lo = {k: float("inf") for k in pos}
    hi = {k: float("-inf") for k in pos}
    moves = 0
    for line in lines:
        letter, number = line.command
        if letter not in KNOWN or int(number) not in KNOWN[letter] or number != int(number) and letter != "G":
            raise SystemExit(f"{gcode_path}: unknown word {letter}{number}")
        for p in line.params:
            if p not in PARAMS:
                raise SystemExit(f"{gcode_path}: unknown parameter {p} in {line.gcode_str}")
        if (letter, number) == ("G", 20):
            unit = 25.4
        if (letter, number) == ("G", 21):
            unit = 1.0
        if letter == "G" and number in (0, 1):
            for k in "XYZ":
                if k in line.params:
                    pos[k] = line.params[k] * unit
            if "F" in line.params and line.params["F"] <= 0:
                raise SystemExit(f"{gcode_path}: non-positive feed in {line.gcode_str}")
            moves += 1
            for k in pos:
                lo[k] = min(lo[k], pos[k])
                hi[k] = max(hi[k], pos[k])
    for k in "XY":
        span = hi[k] - lo[k]
        assert lo[k] >= -1e-6 and hi[k] <= env["XY".index(k)] + 1e-6, f"{gcode_path}: {k} leaves the envelope [{lo[k]}, {hi[k]}]"
    assert hi["Z"] - lo["Z"] <= env[2] + 1e-6, f"{gcode_path}: Z travel beyond the envelope"
    assert lo["Z"] >= floor - 1e-4, f"{gcode_path}: Z {lo['Z']} below the floor {floor}"
    tail = [l.command for l in lines[-3:]]
    assert ("M", 5) in tail and (("M", 2) in tail or ("M", 30) in tail), f"{gcode_path}: does not end with M5 and M2/M30: {tail}"
    assert not re.search(r"\d[eE][-+]?\d", text), f"{gcode_path}: a number in exponent notation"
    print(f"ok {gcode_path}: {len(lines)} lines, {moves} moves, X [{lo['X']:.3f}, {hi['X']:.3f}] Y [{lo['Y']:.3f}, {hi['Y']:.3f}] Z [{lo['Z']:.4f}, {hi['Z']:.4f}] mm")

def main(out):
    out = pathlib.Path(out)
    n = 0
    for gcode in sorted(out.glob("*/*/*.gcode")):
        project = pathlib.Path("projects") / (gcode.parent.parent.name + ".toml")
        check(gcode, project)
        n += 1
    # A panel's one program (issue 14) sits beside its tile folders.
    for gcode in sorted(out.glob("*/panel.gcode")):
        check(gcode, pathlib.Path("projects") / (gcode.parent.name + ".toml"))
        n += 1
    assert n >= 6, f"expected G-code for every example, found {n}"

if __name__ == "__main__":
    main(sys.argv[1])
