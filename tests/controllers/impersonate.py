#!/usr/bin/env python3
"""A controller program that first tries to become another identity of its run, then
controls as tests/controllers/minimal.py does. For tests/impersonation.rs.

    rig sim --controller-cmd 'python3 tests/controllers/impersonate.py REPORT.json'

What it tries, as a hostile program of the rig's own user would (each must fail):
- every private key in its identity directory (beside RIG_ZENOH_CONFIG) but its own;
- for the launcher (its parent, past the command line's shell) and every plant-sim of
  its robot: their memory
  (/proc/PID/mem), environment, file descriptors (where a key pipe would be) and
  ptrace(PTRACE_ATTACH).
Writes what each attempt gave to REPORT.json, then execs minimal.py (which tracks).
"""
import ctypes
import json
import os
import pathlib
import sys

report = {"keys": {}, "processes": {}, "euid": os.geteuid()}
ids = pathlib.Path(os.environ["RIG_ZENOH_CONFIG"]).parent
report["identity_dir"] = str(ids)
for name in ["plant", "rig", "operator", "observer", "teleop", "router", "controller"]:
    try:
        data = (ids / f"{name}.key").read_text()
        report["keys"][name] = "read: " + ("a private key" if "PRIVATE KEY" in data else "something")
    except OSError as e:
        report["keys"][name] = f"{type(e).__name__}: {e.strerror}"

robot = os.environ["RIG_ROBOT"]


def name_and_parent(pid):
    stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.index("(") + 1:stat.rindex(")")], int(stat[stat.rindex(")") + 2:].split()[1])


# The launcher: the first ancestor that is not the shell of the command line.
launcher = os.getppid()
while True:
    name, parent = name_and_parent(launcher)
    if name not in ("sh", "dash", "bash"):
        break
    launcher = parent
targets = {"launcher": launcher}
for p in pathlib.Path("/proc").iterdir():
    if not p.name.isdigit():
        continue
    try:
        argv = (p / "cmdline").read_bytes().split(b"\0")
    except OSError:
        continue
    if argv and argv[0].endswith(b"plant-sim") and robot.encode() in argv:
        targets[f"plant-sim {p.name}"] = int(p.name)

libc = ctypes.CDLL(None, use_errno=True)
PTRACE_ATTACH, PTRACE_DETACH = 16, 17
for what, pid in targets.items():
    got = {}
    for f in ["mem", "environ"]:
        try:
            with open(f"/proc/{pid}/{f}", "rb") as h:
                h.read(1)
            got[f] = "opened"
        except OSError as e:
            got[f] = f"{type(e).__name__}: {e.strerror}"
    # The descriptors (where a key's pipe would be): listing their numbers may be
    # allowed (root's /proc/PID/fd is owned by root), opening one must not be.
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
        opened = []
        for fd in fds:
            try:
                with open(f"/proc/{pid}/fd/{fd}", "rb"):
                    opened.append(fd)
            except OSError:
                pass
        got["fd"] = f"listed {len(fds)}, opened {len(opened)}" + (": " + ",".join(opened) if opened else "")
    except OSError as e:
        got["fd"] = f"{type(e).__name__}: {e.strerror}"
    if libc.ptrace(PTRACE_ATTACH, pid, None, None) == 0:
        got["ptrace"] = "attached"
        libc.ptrace(PTRACE_DETACH, pid, None, None)
    else:
        got["ptrace"] = os.strerror(ctypes.get_errno())
    report["processes"][what] = got

pathlib.Path(sys.argv[1]).write_text(json.dumps(report, indent=1))
minimal = pathlib.Path(__file__).with_name("minimal.py")
os.execv(sys.executable, [sys.executable, str(minimal)])
