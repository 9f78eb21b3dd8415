"""Each kernel of the rollout's control step on a GPU, its time and the code it comes from.

    python benchmarks/profile_step.py --batch 1024 --top 300 --hlo DIR --out P.json
    python benchmarks/step_kernels.py DIR/sweep_chunk.hlo.txt P.json [--rows 40]

Reads the compiled program ``profile_step.py --hlo`` writes and the kernel profile
of its ``--out``, finds the control step's loop body (the largest while loop
body: the one that runs a sample's ``decimation`` steps), and
prints, for every instruction of that body that launches a kernel (a fusion, a
copy, a custom call), its profiled time a step (the profile names a fusion's
kernel as the program names it, with "_" for "."), its kind, how many HLO
instructions it fuses, and the absynth source lines most of them come from (the
program's stack-frame table; the chain's scalar arithmetic, ``sim/scalars.py``,
is counted as ``chain``). Then the step's time by module, the copies XLA
inserts between the step's carried values (``memcpy`` kernels in the profile), and
the step's critical path: the longest chain of kernels through the body's data
dependencies at their profiled times (a kernel below the profile's named ones at
the mean time of those; a copy at the profile's mean copy), the least a step could
take if every kernel ran as soon as its inputs were written.

It imports no JAX: run it wherever the two files are (they come back from a GPU call).
"""

import argparse
import collections
import json
import re
from pathlib import Path

SKIP = ("parameter", "get-tuple-element", "tuple", "constant", "bitcast")
# An instruction: its name, its shape, its opcode, and the rest of its line.
INSTRUCTION = re.compile(r"\s*(?:ROOT )?%([\w.\-]+) = (.+?) ([a-z][\w\-]*)\((.*)")


def computations(text: str) -> dict:
    comps, cur = {}, None
    for line in text.splitlines():
        m = re.match(r"^(?:ENTRY )?%([\w.\-]+) .*\{$", line)
        if m:
            cur = m.group(1)
            comps[cur] = []
        elif line.startswith("}"):
            cur = None
        elif cur:
            comps[cur].append(line)
    return comps


def step_body(comps: dict) -> str:
    """The largest body of a while loop: the control step's (the loop around it, a
    sample's, and the random bits' loops are a fraction of its size)."""
    bodies = [
        re.search(r"body=%([\w.\-]+)", line).group(1)
        for lines in comps.values()
        for line in lines
        if " while(" in line
    ]
    if not bodies:
        raise SystemExit("no while loop in this program")
    return max(bodies, key=lambda b: len(comps.get(b, ())))


class Sources:
    """Source lines of instructions, from the module's stack-frame tables."""

    def __init__(self, text: str):
        def table(head):
            m = re.search(head + r"\n((?:\d+ .*\n)+)", text)
            rows = (line.split(" ", 1) for line in m.group(1).splitlines()) if m else ()
            return {int(a): b for a, b in rows}

        files = {k: v.strip('"').split("absynth/")[-1] for k, v in table("FileNames").items()}
        funcs = {k: v.strip('"') for k, v in table("FunctionNames").items()}
        self.locs, self.frames = {}, {}
        for k, v in table("FileLocations").items():
            d = dict(re.findall(r"(\w+)=(\d+)", v))
            self.locs[k] = (
                files.get(int(d["file_name_id"]), "?"),
                funcs.get(int(d["function_name_id"]), "?"),
                int(d["line"]),
            )
        for k, v in table("StackFrames").items():
            d = dict(re.findall(r"(\w+)=(\d+)", v))
            self.frames[k] = (int(d["file_location_id"]), int(d["parent_frame_id"]))

    def where(self, frame: int) -> str:
        """The innermost ``sim/`` line of a frame's stack, helpers skipped where a
        caller is known."""
        helper, seen = None, set()
        while frame in self.frames and frame not in seen:
            seen.add(frame)
            loc, parent = self.frames[frame]
            f, fn, line = self.locs.get(loc, ("?", "?", 0))
            if f.startswith("sim/"):
                name = f"{f[4:-3]}:{line}:{fn}"
                if not f.startswith(("sim/scalars", "sim/numerics", "sim/batch")):
                    return name
                helper = helper or ("chain:" + fn if f.startswith("sim/scalars") else name)
            if parent == frame:
                break
            frame = parent
        return helper or "?"

    def count(self, lines) -> collections.Counter:
        c = collections.Counter()
        for line in lines:
            m = re.search(r"stack_frame_id=(\d+)", line)
            if m:
                c[self.where(int(m.group(1)))] += 1
        return c


def kernels(text: str, profile: dict | None):
    """``(body, lines, rows)``: the step's loop body, its instruction lines, and a row
    for each of its kernel-launching instructions, costliest first."""
    comps = computations(text)
    body = step_body(comps)
    src = Sources(text)
    steps = profile["steps"] if profile else 1
    times = {}
    for k in (profile or {}).get("top_kernels", []):
        times[k["name"].replace("_", ".")] = k["time_s"] / steps * 1e6
    rows = []
    for line in comps[body]:
        m = INSTRUCTION.match(line)
        if not m or m.group(3) in SKIP:
            continue
        name, shape, op, _ = m.groups()
        kind = re.search(r"kind=(\w+)", line)
        called = re.search(r"calls=%([\w.\-]+)", line)
        fused = comps.get(called.group(1), []) if called else [line]
        rows.append(
            {
                "us": times.get(name.replace("_", "."), None),
                "name": name,
                "op": op,
                "kind": kind.group(1) if kind else "",
                "fused": len(fused),
                "shape": shape,
                "sources": src.count(fused),
            }
        )
    rows.sort(key=lambda r: -(r["us"] or 0.0))
    return body, comps[body], rows


def critical_path(lines: list, rows: list, rest_us: float, copy_us: float):
    """``(us, [(instruction, us), ...])``: the longest path through the step body's
    data dependencies (its instruction ``lines``, in schedule order), each kernel at
    its time in ``rows`` (``rest_us`` where the profile does not name it, ``copy_us``
    for a copy)."""
    times = {r["name"]: r["us"] for r in rows}
    finish, back = {}, {}
    for line in lines:
        m = INSTRUCTION.match(line)
        if not m:
            continue
        name, _, op, rest = m.groups()
        operands = re.findall(r"%([\w.\-]+)", rest.split("calls=")[0].split(", metadata")[0])
        before = max(operands, key=lambda o: finish.get(o, 0.0), default=None)
        if op in SKIP:
            us = 0.0
        elif op == "copy":
            us = copy_us
        else:
            us = times.get(name) if times.get(name) is not None else rest_us
        finish[name] = finish.get(before, 0.0) + us
        back[name] = (before, us)
    node, path = max(finish, key=finish.get), []
    total = finish[node]
    while node is not None and node in back:
        before, us = back[node]
        if us:
            path.append((node, us))
        node = before
    return total, path[::-1]


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("hlo", type=Path, help="sweep_chunk.hlo.txt from profile_step.py --hlo")
    ap.add_argument("profile", type=Path, nargs="?", help="profile_step.py --out JSON")
    ap.add_argument("--rows", type=int, default=40, help="kernels listed (default 40)")
    a = ap.parse_args(argv)
    prof = json.loads(a.profile.read_text())["profile"] if a.profile else None
    body, lines, rows = kernels(a.hlo.read_text(), prof)
    print(f"loop body {body}: {len(rows)} kernel-launching instructions")
    if prof:
        print(
            f"profile: {prof['kernels_per_step']:.1f} kernels a step, "
            f"{prof['device_busy_s'] / prof['steps'] * 1e6:.1f} us busy a step"
        )
    print(f"{'us/step':>8}  {'instruction':<44}{'kind':<8}{'fused':>6}  sources (instructions)")
    for r in rows[: a.rows]:
        us = "" if r["us"] is None else f"{r['us']:.2f}"
        top = ", ".join(f"{k} x{v}" for k, v in r["sources"].most_common(3))
        print(f"{us:>8}  {r['name']:<44}{r['kind'] or r['op']:<8}{r['fused']:>6}  {top}")
    by = collections.defaultdict(lambda: [0.0, 0])
    for r in rows:
        mods = collections.Counter()
        for k, v in r["sources"].items():
            mods[k.split(":")[0]] += v
        key = "copy" if r["op"] == "copy" else (mods.most_common(1)[0][0] if mods else "?")
        by[key][0] += r["us"] or 0.0
        by[key][1] += 1
    print("\nby module (each kernel to the module most of its instructions come from):")
    for k, (us, n) in sorted(by.items(), key=lambda kv: -kv[1][0]):
        print(f"  {us:6.1f} us  {n:3d} kernels  {k}")
    if prof:
        copies = [k for k in prof["top_kernels"] if "memcpy" in k["name"]]
        for k in copies:
            print(
                f"  {k['time_s'] / prof['steps'] * 1e6:6.1f} us  "
                f"{k['count'] / prof['steps']:5.2f} a step  {k['name']} (the copies above)"
            )
        listed = sum(r["us"] or 0.0 for r in rows) + sum(
            k["time_s"] / prof["steps"] * 1e6 for k in copies
        )
        busy = prof["device_busy_s"] / prof["steps"] * 1e6
        print(f"  {busy - listed:6.1f} us  in kernels below the profile's named ones")
        unnamed = [r for r in rows if r["us"] is None and r["op"] != "copy"]
        rest_us = (busy - listed) / max(len(unnamed), 1)
        n_copies = sum(k["count"] for k in copies) / prof["steps"]
        copy_us = sum(k["time_s"] for k in copies) / prof["steps"] * 1e6 / max(n_copies, 1e-9)
        total, path = critical_path(lines, rows, rest_us, copy_us)
        print(
            f"\ncritical path through the body's data dependencies: {total:.1f} us, "
            f"{len(path)} kernels (unnamed kernels at {rest_us:.2f} us, copies at "
            f"{copy_us:.2f} us)"
        )
        for name, us in path:
            print(f"  {us:6.2f}  {name}")


if __name__ == "__main__":
    main()
