"""The lock a killed campaign leaves in its working directory (`make dem` clears it first).

Snakemake locks its working directory (files in `.snakemake/locks/`) and removes the lock as it
exits. A run killed outright (SIGKILL: the end of a session, the OOM killer) leaves the lock, and
the next `make dem` stops with LockException although nothing runs, instead of resuming from the
checkpoints. `python -m pipeline.snakemake_lock [DIR]` removes such a lock, and only when no
Snakemake process runs in DIR (default: here) on this machine. It cannot see one on another
machine: a campaign driven from two login nodes of a cluster is not supported anyway.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from pipeline.errors import UserError


def is_snakemake(argv: list[str]) -> bool:
    """A Snakemake command line: `snakemake ...`, `python .../snakemake ...`, `python -m snakemake ...`."""
    head = argv[:3]
    return any(Path(a).name == "snakemake" for a in head) or "-m snakemake" in " ".join(head)


def running_in(workdir: Path) -> list[int]:
    """PIDs of the Snakemake processes whose working directory is `workdir` (not this process).
    A Snakemake whose working directory cannot be read counts as running there."""
    target, found = workdir.resolve(), []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            argv = (proc / "cmdline").read_bytes().decode(errors="replace").split("\0")
            if not is_snakemake(argv):
                continue
            cwd = Path(os.readlink(proc / "cwd"))
        except FileNotFoundError:   # the process ended meanwhile
            continue
        except PermissionError:
            found.append(int(proc.name))
            continue
        if cwd == target:
            found.append(int(proc.name))
    return found


def clear_stale_lock(workdir: Path) -> list[Path]:
    """Remove the lock files of `workdir/.snakemake/locks` if no Snakemake runs there; the
    removed files. A running Snakemake is a UserError: its lock is not stale."""
    locks = sorted((workdir / ".snakemake" / "locks").glob("*.lock"))
    if not locks:
        return []
    pids = running_in(workdir)
    if pids:
        raise UserError(f"a Snakemake runs in {workdir.resolve()} (pid {', '.join(map(str, pids))}): "
                        "wait for it, or stop it (dem/README.md, 'Running it')")
    for lock in locks:
        lock.unlink()
    return locks


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    workdir = Path(args[0] if args else ".")
    try:
        removed = clear_stale_lock(workdir)
    except UserError as err:
        print(f"make dem: {err}", file=sys.stderr)
        return 2
    if removed:
        print(f"make dem: removed the lock a killed run left in {workdir / '.snakemake' / 'locks'} "
              f"({len(removed)} files); resuming from the checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
