"""Fail if a test run left meshcat servers or Jupyter kernels behind.

    python scripts/leftovers.py snapshot FILE   # before the tests: remember what already runs
    python scripts/leftovers.py check FILE      # after: exit 1 naming every new such process
"""

import os
import sys
import time

PATTERNS = ("meshcat", "ipykernel_launcher", "ipykernel", "jupyter-kernel")


def matching() -> dict[int, str]:
    found = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        if any(p in cmd for p in PATTERNS) and "leftovers.py" not in cmd:
            found[int(pid)] = cmd
    return found


def main() -> int:
    if len(sys.argv) != 3 or sys.argv[1] not in ("snapshot", "check"):
        print(__doc__, file=sys.stderr)
        return 2
    mode, path = sys.argv[1:]
    if mode == "snapshot":
        with open(path, "w") as f:
            f.write("\n".join(map(str, matching())))
        return 0
    before = {int(x) for x in open(path).read().split()} if os.path.exists(path) else set()
    for _ in range(10):  # give exiting kernels a moment
        new = {pid: cmd for pid, cmd in matching().items() if pid not in before}
        if not new:
            print("no meshcat server or notebook kernel left running")
            return 0
        time.sleep(0.5)
    for pid, cmd in new.items():
        print(f"left running after the tests: pid {pid}: {cmd[:160]}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
