#!/usr/bin/env python3
"""Soak test of a fleet: runs `pickfleet launch` until stopped and samples every process.

Every INTERVAL seconds it records, for each process of the fleet (the `launch` supervisor and
every process below it in /proc: learner, actors, evaluators), its role, pid, RSS (VmRSS),
open fds, threads and the /dev/shm files it maps or holds open (and the iceoryx2 records under
/tmp/iceoryx2 it holds open); plus the number of files in /dev/shm (all, and iceoryx2's
`iox2_*`) and the learner's updates and env steps (scraped from its /metrics). After MINUTES
it stops the fleet with SIGINT (a clean stop), checks that none of the files the fleet held is
left, and writes a summary.

    ops/bench/soak.py --transport shm --minutes 30 --interval 60 --out runs/soak-shm
    ops/bench/soak.py --transport zenoh --minutes 30 --interval 60 --out runs/soak-zenoh

Everything else is `config/default.toml` (or --config) with --set overrides; the soak adds
only what isolates it: learner.total_env_steps=0 and learner.max_secs=0 (train until
stopped), checkpoint.dir in OUT, metrics.port=0, a service/key prefix of its own and, for
zenoh, a free loopback endpoint; so two soaks (one per backend) can run at the same time.
Output in OUT: samples.csv (one row per process and sample), launch.log, command.txt,
stop.json (how the stop went and what was left), summary.md and summary.json;
`--summarize --out OUT` recomputes the summary from those (other thresholds, say).

The samples from --warmup minutes on count: the first of them is the start, the last the end.
Exit status 1 when a check fails: a process restarted; its RSS grew by more than
--max-rss-growth % (or --rss-slack-mb, whichever is larger) from the first half of the counted
samples to the second (both the lowest and the highest RSS of the half rose by that much: one
sample that lands inside an update of the learner is not growth); its open fds or threads at
the end (the lowest of the last three samples: a passing peak is not a leak) exceed the start
by more than --fd-slack / --thread-slack;
the /dev/shm files it maps grew; the fleet's /dev/shm files grew; the learner made no update
after the start; the fleet ended by itself or did not stop cleanly; or a /dev/shm or
/tmp/iceoryx2 file that the fleet held is left after the stop. New files in /dev/shm and
/tmp/iceoryx2 that no process holds after the stop are listed but not a check (other work on
the machine may make them). Python 3 standard library only.
"""

import argparse
import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children_of():
    """Map ppid -> [pid] over every process in /proc."""
    tree = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] == "Z":
            continue
        tree.setdefault(int(fields[1]), []).append(int(entry))
    return tree


def fleet_pids(root):
    tree, pids, todo = children_of(), [], [root]
    while todo:
        pid = todo.pop()
        pids.append(pid)
        todo.extend(tree.get(pid, []))
    return pids


def role(pid):
    """`launch`, `learner`, `actor-0`, `evaluator-0`, … from the command line."""
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        argv = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    if len(argv) < 2 or "pickfleet" not in os.path.basename(argv[0]):
        return os.path.basename(argv[0]) if argv else "?"
    name = argv[1]
    if "--id" in argv[:-1]:
        name += "-" + argv[argv.index("--id") + 1]
    return name


def status_field(pid, key):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


IOX2_DIR = "/tmp/iceoryx2/"  # iceoryx2's node and service records (its default root)


def shm_files(pid):
    """The /dev/shm files that `pid` maps or holds open, the /tmp/iceoryx2 files it holds
    open, and its number of open fds."""
    files, records = set(), set()

    def note(path):
        path = path.removesuffix(" (deleted)")
        if path.startswith("/dev/shm/"):
            files.add(path)
        elif path.startswith(IOX2_DIR):
            records.add(path)

    with open(f"/proc/{pid}/maps") as f:
        for line in f:
            parts = line.split(None, 5)
            if len(parts) == 6:
                note(parts[5].strip())
    fd_dir = f"/proc/{pid}/fd"
    fds = 0
    for fd in os.listdir(fd_dir):
        fds += 1
        try:
            note(os.readlink(f"{fd_dir}/{fd}"))
        except OSError:
            continue
    return files, records, fds


def sample_process(pid):
    files, records, fds = shm_files(pid)
    return {
        "role": role(pid),
        "pid": pid,
        "rss_kb": status_field(pid, "VmRSS"),
        "fds": fds,
        "threads": status_field(pid, "Threads"),
        "shm_files": len(files),
    }, files | records


def dev_shm():
    names = os.listdir("/dev/shm")
    return len(names), sum(1 for n in names if n.startswith("iox2_"))


def scrape(url, name):
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            body = r.read().decode()
    except OSError:
        return ""
    for line in body.splitlines():
        if line.startswith(name + " ") or line.startswith(name + "{"):
            return line.rsplit(" ", 1)[1]
    return ""


def learner_url(log_path):
    try:
        with open(log_path, errors="replace") as f:
            found = re.findall(r"learner metrics at (http://\S+)", f.read())
    except OSError:
        return None
    return found[-1] if found else None


def held_anywhere():
    """/dev/shm and /tmp/iceoryx2 files that any live process maps or holds open."""
    held = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                files, records, _ = shm_files(int(entry))
                held |= files | records
            except OSError:
                continue
    return held


def iceoryx2_files():
    """Every file under /tmp/iceoryx2 (iceoryx2's node and service records)."""
    found = set()
    for top, _, names in os.walk("/tmp/iceoryx2"):
        found |= {os.path.join(top, n) for n in names}
    return found


def default_bin():
    target = os.environ.get("CARGO_TARGET_DIR") or os.path.join(ROOT, "target")
    return os.path.join(target, "release", "pickfleet")


def commit():
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""
    return out + ("+changes" if dirty else "")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--transport", choices=["shm", "zenoh"], default="shm")
    p.add_argument("--actors", type=int, default=2)
    p.add_argument("--minutes", type=float, default=30)
    p.add_argument("--interval", type=float, default=60, help="seconds between samples")
    p.add_argument("--warmup", type=float, default=5, help="minutes before growth counts")
    p.add_argument("--max-rss-growth", type=float, default=5.0,
                   help="percent of the lowest RSS of the first half")
    p.add_argument("--rss-slack-mb", type=float, default=16.0,
                   help="RSS growth always allowed (small processes)")
    p.add_argument("--fd-slack", type=int, default=3)
    p.add_argument("--thread-slack", type=int, default=4)
    p.add_argument("--out", required=True)
    p.add_argument("--summarize", action="store_true",
                   help="run nothing: recompute OUT's summary from its samples.csv and stop.json "
                        "(with this command's thresholds)")
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[], dest="sets")
    p.add_argument("--bin", default=default_bin(),
                   help="the pickfleet binary (default $CARGO_TARGET_DIR or target/, release)")
    args = p.parse_args()
    if args.summarize:
        return write_summary(os.path.abspath(args.out), args)
    if not os.path.exists(args.bin):
        p.error(f"{args.bin} not found: build it (cargo build --release) or pass --bin")

    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    shutil.rmtree(os.path.join(out, "checkpoints"), ignore_errors=True)  # OUT is the soak's own
    name = f"soak{os.getpid()}"
    endpoint = f'["tcp/127.0.0.1:{free_port()}"]'
    sets = [
        "learner.total_env_steps=0",
        "learner.max_secs=0",
        "metrics.port=0",
        f"checkpoint.dir='{out}/checkpoints'",
        f"transport.shm.service_prefix='{name}'",
        f"transport.zenoh.key_prefix='{name}'",
    ]
    if args.transport == "zenoh":
        sets += [f"transport.zenoh.listen={endpoint}", f"transport.zenoh.connect={endpoint}"]
    command = [args.bin, "launch", "--actors", str(args.actors), "--transport", args.transport]
    if args.config:
        command += ["--config", args.config]
    for s in sets + args.sets:
        command += ["--set", s]

    shm_before = set(os.listdir("/dev/shm"))
    iox_before = iceoryx2_files()
    run_commit = commit()
    log_path = os.path.join(out, "launch.log")
    log = open(log_path, "w")
    env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "info"))
    env.pop("LD_LIBRARY_PATH", None)
    started = time.time()
    launch = subprocess.Popen(
        command, cwd=ROOT, stdout=log, stderr=log, env=env, start_new_session=True
    )
    with open(os.path.join(out, "command.txt"), "w") as f:
        f.write(" ".join(command) + "\n")
    print(f"soak: launch pid {launch.pid}, {args.transport}, {args.minutes} min -> {out}",
          flush=True)

    columns = ["t_s", "role", "pid", "rss_kb", "fds", "threads", "shm_files",
               "fleet_shm_files", "fleet_iox2_records", "dev_shm", "dev_shm_iox2", "updates",
               "env_steps"]
    samples, seen_files, ended_early = [], set(), None
    with open(os.path.join(out, "samples.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        next_at = started
        while True:
            next_at += args.interval
            while time.time() < next_at and launch.poll() is None:
                time.sleep(min(1.0, max(0.0, next_at - time.time())))
            if launch.poll() is not None:
                ended_early = launch.returncode
                break
            t = round(time.time() - started)
            rows, fleet_files = [], set()
            for pid in fleet_pids(launch.pid):
                try:
                    row, files = sample_process(pid)
                except (OSError, IndexError, ValueError):
                    continue  # ended between the listing and the reads
                rows.append(row)
                fleet_files |= files
            seen_files |= fleet_files
            total, iox2 = dev_shm()
            url = learner_url(log_path)
            updates = number(scrape(url, "pickfleet_learner_updates_total")) if url else None
            steps = number(scrape(url, "pickfleet_learner_env_steps_total")) if url else None
            shm = sum(1 for f in fleet_files if f.startswith("/dev/shm/"))
            for row in rows:
                row.update(t_s=t, fleet_shm_files=shm,
                           fleet_iox2_records=len(fleet_files) - shm, dev_shm=total,
                           dev_shm_iox2=iox2, updates=updates, env_steps=steps)
                writer.writerow(row)
                samples.append(row)
            f.flush()
            print(f"soak: t={t}s processes={len(rows)} fleet_shm={shm} "
                  f"iox2_records={len(fleet_files) - shm} "
                  f"updates={updates} steps={steps} " + " ".join(
                      f"{r['role']}:{r['rss_kb'] // 1024}M/{r['fds']}fd/{r['threads']}t"
                      f"/{r['shm_files']}shm" for r in rows), flush=True)
            if t >= args.minutes * 60:
                break

    # A clean stop: SIGINT to the supervisor, which stops its children in order.
    stop_status = ended_early
    if ended_early is None:
        launch.send_signal(signal.SIGINT)
        try:
            stop_status = launch.wait(timeout=300)
        except subprocess.TimeoutExpired:
            launch.kill()
            stop_status = f"killed after 300 s: {launch.wait()}"
    log.close()
    time.sleep(1)
    left = sorted(f for f in seen_files if os.path.exists(f))
    # Files that appeared in /dev/shm or /tmp/iceoryx2 while the soak ran and that no live
    # process holds: the fleet's if nothing else on the machine used iceoryx2 meanwhile (so
    # not a check: other work may have).
    held = held_anywhere()
    orphans = sorted(n for n in set(os.listdir("/dev/shm")) - shm_before
                     if f"/dev/shm/{n}" not in held)
    orphans += sorted(iceoryx2_files() - iox_before - held)

    stop = {
        "commit": run_commit,
        "transport": args.transport,
        "interval_s": args.interval,
        "minutes": args.minutes,
        "seen": {"dev_shm": sum(1 for f in seen_files if f.startswith("/dev/shm/")),
                 "iox2_records": sum(1 for f in seen_files if f.startswith(IOX2_DIR))},
        "stop_status": stop_status,
        "ended_early": ended_early,
        "left_after_stop": left,
        "new_unheld_files_after_stop": orphans,
    }
    with open(os.path.join(out, "stop.json"), "w") as f:
        json.dump(stop, f, indent=2, default=str)
    return write_summary(out, args)


def write_summary(out, args):
    """summary.json and summary.md of OUT from its samples.csv, stop.json and command.txt."""
    samples = []
    with open(os.path.join(out, "samples.csv"), newline="") as f:
        for row in csv.DictReader(f):
            for key, value in row.items():
                if key != "role":
                    row[key] = number(value)
            samples.append(row)
    with open(os.path.join(out, "stop.json")) as f:
        stop = json.load(f)
    with open(os.path.join(out, "command.txt")) as f:
        command = f.read().strip()
    summary = summarize(samples, args, stop, command)
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    with open(os.path.join(out, "summary.md"), "w") as f:
        f.write(markdown(summary))
    print(markdown(summary), flush=True)
    return 0 if summary["ok"] else 1


def number(text):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return int(value) if value.is_integer() else value


METRICS = ["rss_kb", "fds", "threads", "shm_files"]


def rss_growth(after, mid_t):
    """Growth of RSS over the counted samples, robust to where one sample falls: the learner's
    RSS swings by 100 MB and more between a sample inside an update and one between two. The
    counted samples are split at the middle; both the lowest and the highest RSS of the second
    half are compared with those of the first half, and the smaller rise counts (a leak raises
    both; a sample that happens to land in an update raises only the highest)."""
    first = [r["rss_kb"] for r in after if r["t_s"] < mid_t] or [after[0]["rss_kb"]]
    second = [r["rss_kb"] for r in after if r["t_s"] >= mid_t] or [after[-1]["rss_kb"]]
    return {"first_half": [min(first), max(first)], "second_half": [min(second), max(second)],
            "growth": min(min(second) - min(first), max(second) - max(first))}


def summarize(samples, args, stop, command):
    warm_s = args.warmup * 60
    failures = []
    times = sorted({s["t_s"] for s in samples})
    after_t = [t for t in times if t >= warm_s] or times[-1:]
    start_t = after_t[0] if after_t else 0
    end_t = after_t[-1] if after_t else 0
    mid_t = min(after_t, key=lambda t: abs(t - (start_t + end_t) / 2)) if after_t else 0
    by_role = {}
    for s in samples:
        by_role.setdefault(s["role"], []).append(s)
    roles = []
    for name, rows in sorted(by_role.items(), key=lambda kv: role_order(kv[0])):
        pids = sorted({r["pid"] for r in rows})
        after = [r for r in rows if r["t_s"] >= warm_s] or rows[-1:]
        start, end = after[0], after[-1]
        mid = min(after, key=lambda r: abs(r["t_s"] - mid_t))
        entry = {"role": name, "pids": pids, "restarts": len(pids) - 1,
                 "t_s": [start["t_s"], mid["t_s"], end["t_s"]]}
        for key in METRICS:
            entry[key] = {"first": rows[0][key], "start": start[key], "mid": mid[key],
                          "end": end[key], "end_minus_start": end[key] - start[key],
                          "max_after_start": max(r[key] for r in after),
                          "settled_end": min(r[key] for r in after[-3:])}
        rss = entry["rss_kb"]
        rss.update(rss_growth(after, mid_t))
        allowed_kb = max(rss["first_half"][0] * args.max_rss_growth / 100,
                         args.rss_slack_mb * 1024)
        entry["rss_growth_pct"] = round(100.0 * rss["growth"] / max(rss["first_half"][0], 1), 2)
        entry["rss_allowed_growth_mb"] = round(allowed_kb / 1024, 1)
        roles.append(entry)
        if rss["growth"] > allowed_kb:
            failures.append(f"{name}: RSS grew {rss['growth'] / 1024:.1f} MB "
                            f"({entry['rss_growth_pct']:+.1f} %) from the first half to the "
                            f"second, over the {allowed_kb / 1024:.1f} MB allowed")
        # A leaked fd or thread stays: the lowest of the last three samples counts, not a
        # passing peak (zenoh's runtime starts threads for a while now and then).
        for key, slack in (("fds", args.fd_slack), ("threads", args.thread_slack),
                           ("shm_files", 0)):
            m = entry[key]
            if m["settled_end"] > m["start"] + slack:
                failures.append(f"{name}: {key} grew from {m['start']} to "
                                f"{m['settled_end']} at the end (slack {slack})")
        if len(pids) > 1:
            failures.append(f"{name}: restarted {len(pids) - 1} time(s)")

    at = {t: next(s for s in samples if s["t_s"] == t) for t in times}
    fleet = {}
    for key in ("fleet_shm_files", "fleet_iox2_records", "dev_shm", "dev_shm_iox2", "updates",
                "env_steps"):
        fleet[key] = {"first": at[times[0]].get(key) if times else None,
                      "start": at[start_t].get(key) if times else None,
                      "mid": at[mid_t].get(key) if times else None,
                      "end": at[end_t].get(key) if times else None}
    for key in ("fleet_shm_files", "fleet_iox2_records"):
        counted = [at[t].get(key) for t in after_t if at[t].get(key) is not None]
        fleet[key]["max_after_start"] = max(counted) if counted else None
        if counted and max(counted) > counted[0]:
            failures.append(f"the fleet's {key} grew from {counted[0]} to {max(counted)} "
                            "after the start")
    updates = fleet["updates"]
    if not samples:
        failures.append("no process of the fleet was sampled")
    elif not (isinstance(updates["start"], (int, float))
              and isinstance(updates["end"], (int, float)) and updates["end"] > updates["start"]):
        failures.append(f"the learner made no update after the start: {updates}")
    left, ended_early = stop["left_after_stop"], stop["ended_early"]
    stop_status = stop["stop_status"]
    if left:
        failures.append(f"{len(left)} file(s) of the fleet left after the stop: {left[:5]}")
    if ended_early is not None:
        failures.append(f"the fleet ended by itself ({ended_early}) before the soak did")
    if stop_status not in (0, None):
        failures.append(f"the stop was not clean: {stop_status}")
    orphans = stop["new_unheld_files_after_stop"]
    return {
        "commit": stop.get("commit") or commit(),
        "command": command,
        "transport": stop["transport"],
        "minutes": stop["minutes"],
        "interval_s": stop["interval_s"],
        "warmup_min": args.warmup,
        "thresholds": {"max_rss_growth_pct": args.max_rss_growth,
                       "rss_slack_mb": args.rss_slack_mb, "fd_slack": args.fd_slack,
                       "thread_slack": args.thread_slack},
        "samples": len(times),
        "t_s": {"start": start_t, "mid": mid_t, "end": end_t},
        "roles": roles,
        "fleet": fleet,
        "fleet_files_seen": stop["seen"],
        "stop_status": str(stop_status),
        "left_after_stop": left,
        "new_unheld_files_after_stop": len(orphans),
        "new_unheld_files_after_stop_first": orphans[:20],
        "failures": failures,
        "ok": not failures,
    }


def role_order(name):
    first = {"launch": 0, "learner": 1}.get(name)
    if first is not None:
        return (first, 0, name)
    kind, _, num = name.rpartition("-")
    return (2, kind, int(num) if num.isdigit() else 0)


def markdown(s):
    t = s["t_s"]
    f = s["fleet"]
    lines = [
        f"{s['transport']}, commit {s['commit']}: {s['samples']} samples every "
        f"{s['interval_s']:g} s; start = t {t['start']} s (after {s['warmup_min']:g} min of "
        f"warm-up), middle = t {t['mid']} s, end = t {t['end']} s",
        "",
        "| process | RSS MB start / mid / end | RSS MB min–max, 1st half → 2nd half | RSS growth "
        "| fds start / mid / end (max) | threads start / mid / end (max) "
        "| /dev/shm files start / mid / end (max) | restarts |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def triple(m):
        return " / ".join(str(m[k]) for k in ("start", "mid", "end")) + \
            f" ({m['max_after_start']})"

    def mb(kb):
        return f"{kb / 1024:.1f}"

    for r in s["roles"]:
        rss = r["rss_kb"]
        (a, b), (c, d) = rss["first_half"], rss["second_half"]
        lines.append(
            f"| {r['role']} | {' / '.join(mb(rss[k]) for k in ('start', 'mid', 'end'))} "
            f"| {mb(a)}–{mb(b)} → {mb(c)}–{mb(d)} | {rss['growth'] / 1024:+.1f} MB "
            f"({r['rss_growth_pct']:+.1f} %) | {triple(r['fds'])} | {triple(r['threads'])} | "
            f"{triple(r['shm_files'])} | {r['restarts']} |")
    u, e, fs = f["updates"], f["env_steps"], f["fleet_shm_files"]
    rec = f["fleet_iox2_records"]
    lines += [
        "",
        f"learner updates start / mid / end: {u['start']} / {u['mid']} / {u['end']}; "
        f"env steps: {e['start']} / {e['mid']} / {e['end']}",
        "",
        f"the fleet's /dev/shm files start / mid / end: {fs['start']} / {fs['mid']} / "
        f"{fs['end']} (max after the start {fs['max_after_start']}); iceoryx2 records it holds "
        f"in /tmp/iceoryx2: {rec['start']} / {rec['mid']} / {rec['end']} (max "
        f"{rec['max_after_start']}); distinct over the run: {s['fleet_files_seen']['dev_shm']} "
        f"and {s['fleet_files_seen']['iox2_records']}; stop: {s['stop_status']}; of these left "
        f"after the stop: {len(s['left_after_stop'])}; new files in /dev/shm and /tmp/iceoryx2 "
        f"that no process holds after the stop: {s['new_unheld_files_after_stop']}",
        "",
        "result: " + ("ok" if s["ok"] else "FAILED: " + "; ".join(s["failures"])),
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
