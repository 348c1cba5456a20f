"""The whole procedure over UDP against ``rths lab-server``, compared with the offline clock
(issue 12's acceptance; prints numbers, asserts nothing about timing).

With ``rths lab-server CONFIG --port P [--realtime]`` running in its own process, runs the
unchanged commands ``rths identify``, ``rths compensate``, ``rths stability`` and ``rths run
--paced [--realtime] --backend udp://127.0.0.1:P``, then ``rths run`` of the same test with
the same compensator on the offline clock (the virtual lab inlined in compiled code), and
prints side by side: each command's exit and wall time, the run's resonance errors (dB)
over UDP and offline and their difference (target: within 0.2 dB), the record layouts
(channel names, sample counts; target: the same), the link's counts (lost samples, missed
commands, the host's longest pause) and the lab server's clock slips.

``--watchdog-missed N`` runs the test a second time over UDP with ``[run.safety]
watchdog_missed = N`` (a copy of the config; the same compensator) and compares that run
with the offline one too: on a machine whose scheduler stalls the loop for more than ten
periods now and then (a virtual machine), the unchanged safety setting aborts the paced run
("deadline watchdog") however fast the loop is; the lab server's own watchdog still guards
the table.

Run: ``python benchmarks/bench_udp_procedure.py [--config examples/notional_6dof.toml]
[--duration 300] [--plain] [--watchdog-missed 200] [--out DIR] [--json]``.
``--duration`` shortens the runs; ``--plain`` serves and runs without ``--realtime``;
``--compensator FILE`` skips identify and compensate; ``--lockstep`` serves with
``--lockstep`` (each tick waits for the host's command: the
pseudo-dynamic case, immune to the machine's stalls).
Other engineers' work shares the machine: the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import tomli_w

from rths.io.records import read_run

ROOT = Path(__file__).resolve().parents[1]


class Server:
    """``rths lab-server`` in a child process; its log is kept."""

    def __init__(self, config: Path, log: Path, *extra: str):
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
        self.log_path = log
        self.log = open(log, "w", encoding="utf-8")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rths.cli.main", "lab-server", str(config), "--port", "0",
             *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        for line in self.proc.stdout:
            self.log.write(line)
            m = re.search(r"on udp://[^ ]+:(\d+) ", line)
            if m:
                self.port = int(m.group(1))
                break
        else:
            raise RuntimeError(f"lab-server did not start (log {log})")
        self.lines: list[str] = []
        import threading

        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            self.log.write(line)
            self.log.flush()

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.thread.join(2)
        self.log.close()


def rths(*args: str) -> tuple[int, float, str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), MPLBACKEND="Agg")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "rths.cli.main", *args], capture_output=True,
                       text=True, env=env)  # fmt: skip
    return p.returncode, time.perf_counter() - t0, p.stdout, p.stderr


def _json_tail(text: str) -> dict:
    """The run's ``--json`` summary, with the link's counts from the summary.json beside
    its record (``rths run --json`` prints a short summary without them)."""
    start = text.find("{")
    out = json.loads(text[start:]) if start >= 0 else {}
    record = out.get("record")
    if record and "link" not in out:
        full = Path(record).with_name("summary.json")
        if full.is_file():
            out["link"] = json.loads(full.read_text(encoding="utf-8")).get("link")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "examples" / "notional_6dof.toml")
    ap.add_argument("--duration", type=float, default=None, help="run excitation (s)")
    ap.add_argument("--plain", action="store_true", help="no --realtime on either side")
    ap.add_argument("--lockstep", action="store_true",
                    help="serve with --lockstep (the rig's clock follows the host)")  # fmt: skip
    ap.add_argument("--watchdog-missed", type=int, default=None,
                    help="also run with this [run.safety] watchdog_missed")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="keep the results here")
    ap.add_argument("--compensator", type=Path, default=None,
                    help="skip identify and compensate; use this compensator")  # fmt: skip
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rt = () if a.plain else ("--realtime",)
    out: dict = {"cpus": len(os.sched_getaffinity(0)), "load_avg_start": os.getloadavg(),
                 "realtime": not a.plain, "lockstep": a.lockstep, "steps": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as td:
        work = a.out or Path(td)
        work.mkdir(parents=True, exist_ok=True)
        cfg = str(a.config)
        srv = Server(
            a.config, work / "lab-server.log", *rt, *(("--lockstep",) if a.lockstep else ())
        )
        url = f"udp://127.0.0.1:{srv.port}"
        comp = str(a.compensator or work / "comp" / "compensator.json")
        dur = () if a.duration is None else ("--duration", f"{a.duration:g}")
        steps = [
            ("identify", ("identify", cfg, "--backend", url, "--out", str(work / "ident"))),
            ("compensate", ("compensate", cfg, "--backend", url, "--out", str(work / "comp"))),
            ("stability", ("stability", cfg, "--backend", url, "--compensator", comp,
                           "--out", str(work / "stab"))),
            ("run over UDP", ("run", cfg, "--backend", url, "--paced", *rt, "--compensator",
                              comp, "--out", str(work / "run_udp"), "--json", *dur)),
        ]  # fmt: skip
        if a.compensator is not None:
            steps = steps[2:]
        if a.watchdog_missed is not None:
            d = tomllib.loads(a.config.read_text(encoding="utf-8"))
            d.setdefault("run", {}).setdefault("safety", {})["watchdog_missed"] = a.watchdog_missed
            relaxed = work / f"watchdog_{a.watchdog_missed}.toml"
            relaxed.write_text(tomli_w.dumps(d), encoding="utf-8")
            steps.append((f"run UDP, watchdog_missed {a.watchdog_missed}",
                          ("run", str(relaxed), "--backend", url, "--paced", *rt,
                           "--compensator", comp, "--out", str(work / "run_udp_relaxed"),
                           "--json", *dur)))  # fmt: skip
        try:
            for name, args in steps:
                code, wall, so, se = rths(*args, "--overwrite")
                err = se.strip().splitlines()[-1] if code and se.strip() else None
                out["steps"].append({"step": name, "exit": code, "wall_s": wall, "error": err})
                if name == "run over UDP":
                    out["udp"] = _json_tail(so)
                elif name.startswith("run"):
                    out["udp_relaxed"] = _json_tail(so)
                if code not in (0, 1) and not name.startswith("run"):
                    break  # 1: finished with targets missed, or a run that aborted
        finally:
            srv.stop()
        out["server_clock_slips"] = sum("clock_slip" in x for x in srv.lines)
        out["server_events"] = [x for x in srv.lines if "clock_slip" not in x][-12:]
        if "udp" in out or "udp_relaxed" in out:
            offline_out = str(work / "run_offline")
            code, wall, so, se = rths(
                "run", cfg, "--compensator", comp, "--out", offline_out, "--json", "--overwrite",
                *dur,
            )  # fmt: skip
            err = se.strip().splitlines()[-1] if code and se.strip() else None
            out["steps"].append({"step": "run offline", "exit": code, "wall_s": wall, "error": err})
            out["offline"] = _json_tail(so)
            layouts = {}
            for key in ("udp", "udp_relaxed", "offline"):
                path = out.get(key, {}).get("record")
                if path:
                    r = read_run(path, load_signals=False)
                    layouts[key] = {"channels": list(r.channel_names), "n": r.n_samples}
            out["layouts"] = layouts
    out["load_avg_end"] = os.getloadavg()
    if a.json:
        print(json.dumps(out, indent=1, default=str))
        return 0
    la0, la1 = out["load_avg_start"][0], out["load_avg_end"][0]
    print(f"machine: {out['cpus']} cores, load average {la0:.2f} at the start, {la1:.2f} at "
          f"the end; {'real-time' if out['realtime'] else 'plain'} server and run"
          f"{', the server in lockstep' if out['lockstep'] else ''}")  # fmt: skip
    for s in out["steps"]:
        print(f"  {s['step']:>13}: exit {s['exit']}  {s['wall_s']:7.1f} s"
              + (f"  ({s['error']})" if s["error"] else ""))  # fmt: skip
    print(f"  lab-server clock slips (a tick > 10 periods late): {out['server_clock_slips']}")
    off = out.get("offline", {})
    lay = out.get("layouts", {})
    for key, label in (("udp", "unchanged config"), ("udp_relaxed", "relaxed deadline watchdog")):
        udp = out.get(key)
        if not udp:
            continue
        print(f"\nrun over UDP ({label}): {udp.get('outcome')}; lateness {udp.get('lateness_us')}"
              f", overruns {udp.get('overruns')}")  # fmt: skip
        link = udp.get("link") or {}
        cc = link.get("controller_counters") or {}
        if link:
            print(f"link: {link.get('samples')} samples, lost {link.get('lost')}, late "
                  f"{link.get('late')}; controller: commands missed {cc.get('commands_missed')}"
                  f" (predicted {cc.get('commands_predicted', 0)}, late "
                  f"{cc.get('commands_late')}), late ticks {cc.get('ticks_late')}; the host's "
                  f"longest pause {link.get('host_pause_max_ms', 0.0):.1f} ms")  # fmt: skip
        if udp.get("resonances") and off.get("resonances"):
            head = f"{'resonance':>24} {'f_ref Hz':>9} {'UDP dB':>8} {'offline dB':>10}"
            print(head + f" {'diff dB':>8}")
            worst = 0.0
            for ru, ro in zip(udp["resonances"], off["resonances"], strict=False):
                d = ru["err_db"] - ro["err_db"]
                worst = max(worst, abs(d))
                print(f"{ru['shape']:>24} {ru['f_ref_hz']:9.3f} {ru['err_db']:+8.2f} "
                      f"{ro['err_db']:+10.2f} {d:+8.3f}")  # fmt: skip
            print(f"largest difference {worst:.3f} dB (target 0.2 dB); RMS error over the band"
                  f" UDP {udp.get('rms_err_db', float('nan')):.2f} dB, offline "
                  f"{off.get('rms_err_db', float('nan')):.2f} dB")  # fmt: skip
        if key in lay and "offline" in lay:
            same = lay[key]["channels"] == lay["offline"]["channels"]
            print(f"record layout: {'the same' if same else 'DIFFERENT'} channels "
                  f"({len(lay[key]['channels'])}), samples UDP {lay[key]['n']}, "
                  f"offline {lay['offline']['n']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
