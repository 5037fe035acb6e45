"""Old (pairs_*_replaced.jsonl) against new records of the same (robot, task, intent, seed).

python runs/audio_budget/compare_replaced.py [--robot Baxter] [--task pour]
"""
import argparse
import json

ap = argparse.ArgumentParser()
ap.add_argument("--robot", nargs="+", default=["Panda", "Baxter"])
ap.add_argument("--task", default="pour")
a = ap.parse_args()
D = "runs/audio_budget"
for robot in a.robot:
    old = {(r["mode"], r["seed"]): r for r in map(json.loads, open(f"{D}/pairs_{robot}_replaced.jsonl"))}
    new = {(r["mode"], r["seed"]): r for r in map(json.loads, open(f"{D}/pairs_{robot}.jsonl"))
           if r["task"] == a.task and (r["mode"], r["seed"]) in old}
    for k in sorted(new, key=lambda k: (k[0], k[1])):
        o, n = old[k], new[k]
        print(f"{robot} {a.task}/{k[0]} seed {k[1]}: label {o['label']}->{n['label']} "
              f"{'+'.join(o['failure_types']) or '-'}->{'+'.join(n['failure_types']) or '-'}; "
              f"loudest 300 ms {o['loudest_300ms_dbfs']:.1f} at {o['loudest_at_s']:.2f} s -> "
              f"{n['loudest_300ms_dbfs']:.1f} at {n['loudest_at_s']:.2f} s; peak {o['peak_dbfs']:.1f} -> "
              f"{n['peak_dbfs']:.1f} dBFS; clipped {o['clipped_samples']} -> {n['clipped_samples']}; "
              f"violations {n.get('robot_contact_violations')}")
