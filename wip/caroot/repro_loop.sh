#!/bin/bash
# repro_loop.sh ROUNDS PARALLEL [WAIT_S]: start the instrumented server, then ROUNDS rounds of
# PARALLEL concurrent pyepics watch clients (5 PVs each); prints each miss. Loopback only.
set -u
cd "$(dirname "$0")/../.."
ROUNDS=${1:-20}; PAR=${2:-8}; WAIT=${3:-3}
OUT=${OUT:-/tmp/caroot_run}
source wip/caroot/start_server.sh 5994
NAMES="RFGUN:T_G RFGUN:TICK:TIME RFGUN:T_1 RFGUN:PID:SENSORS RFGUN:SP"
miss=0; total=0
for r in $(seq 1 $ROUNDS); do
  pids=()
  for i in $(seq 1 $PAR); do
    nice -n 19 $PY wip/caroot/repro_client.py $WAIT $NAMES >$OUT/c_${r}_$i.json 2>$OUT/c_${r}_$i.err &
    pids+=($!)
  done
  for p in "${pids[@]}"; do wait $p; done
  for i in $(seq 1 $PAR); do
    total=$((total+1))
    if ! grep -q '"missing": \[\]' $OUT/c_${r}_$i.json; then miss=$((miss+1)); echo "round $r client $i: $(head -c 1500 $OUT/c_${r}_$i.json)"; fi
  done
done
echo "clients with a PV without its first value: $miss / $total"
kill -INT $SRV; sleep 1; kill $SRV 2>/dev/null; kill $REP 2>/dev/null
wait 2>/dev/null
