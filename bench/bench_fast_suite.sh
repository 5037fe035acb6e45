#!/bin/bash
# Times the fast suite (pytest -m "not sim") of two checkouts in turn, ROUNDS rounds, so that both see the same
# machine noise. Each run has its own checkout first on sys.path and reads its own pyproject.toml.
#
#   bash bench/bench_fast_suite.sh OLD_CHECKOUT NEW_CHECKOUT [ROUNDS] [pyc]
#
# "pyc" lets Python keep .pyc files (its default; some sandboxes set PYTHONDONTWRITEBYTECODE=1), after one short
# warm-up run of each checkout. Prints per run: the test summary, then checkout, wall, user and sys seconds, and
# the CPU time the hypervisor gave to others while this VM wanted it (steal, from /proc/stat; 0 on bare metal), and
# the CPU seconds of a fixed pure-Python loop just before the run (how fast this machine's CPUs ran then).
set -euo pipefail
old=$(cd "$1" && pwd); new=$(cd "$2" && pwd); rounds=${3:-3}; mode=${4:-nopyc}
unset_pyc=()
if [ "$mode" = pyc ]; then unset_pyc=(-u PYTHONDONTWRITEBYTECODE); fi
loop_s() { python -c "import time; t = time.process_time(); sum(i * i for i in range(3_000_000)); print(f'{time.process_time() - t:.2f}')"; }
steal() { awk '/^cpu /{print $9}' /proc/stat; }   # clock ticks, all CPUs together
fast() {   # fast DIR [PYTEST ARGS...]
  local d=$1 s0; shift
  echo "  fixed loop $(loop_s) s CPU"
  s0=$(steal)
  (cd "$d" && /usr/bin/time -f "$d $mode %e s wall %U user %S sys" env "${unset_pyc[@]}" PYTHONPATH="$d:$d/tests" \
    python -m pytest -p no:cacheprovider -q -m "not sim" "$@" 2>&1 | tail -2)
  echo "  steal $(( ($(steal) - s0) / $(getconf CLK_TCK) )) s"
}
if [ "$mode" = pyc ]; then for d in "$old" "$new"; do fast "$d" tests/test_layers.py > /dev/null; done; fi
for _ in $(seq "$rounds"); do
  for d in "$old" "$new"; do fast "$d"; done
done
