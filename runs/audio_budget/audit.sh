#!/bin/bash
# Issue-30 audit, resumable (each step skips what its log already holds). Run from the repo root:
#   nohup bash runs/audio_budget/audit.sh > runs/audio_budget/LOG 2>&1 &
#   or from a worktree of a commit, writing here:
#   cd /tmp/wt && PYTHONPATH=/tmp/wt AUDIT_DIR=/work/main/runs/audio_budget bash runs/audio_budget/audit.sh
set -u
D=${AUDIT_DIR:-runs/audio_budget}
# 1. episode digests before (commit 52ca852, worktree /tmp/fino_before) and after: rgb/depth/proprio/events
if [ ! -s $D/digest_after.txt ] && [ -d /tmp/fino_before ]; then
  [ -s $D/digest_before.txt ] || (cd /tmp/fino_before && env -u NUMBA_CPU_NAME PYTHONPATH=/tmp/fino_before \
      nice -n 5 python bench/episode_digest.py) > $D/digest_before.txt 2>$D/digest_before.err
  nice -n 5 python bench/episode_digest.py > $D/digest_after.txt 2>$D/digest_after.err
fi
# 2. every (task, intent) pair at severity 1, seed-major over both robots
for n in $(seq ${AUDIT_FROM:-1} 20); do
  for robot in Panda Baxter; do
    nice -n 5 python bench/check_audio.py --pairs --seeds $n --robot $robot --log $D/pairs_$robot.jsonl \
        > $D/pairs_$robot.txt 2>>$D/pairs_$robot.err
  done
  echo "$(date -u +%H:%M:%S) seeds 0..$((n-1)) done"
done
