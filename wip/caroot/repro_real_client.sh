#!/bin/bash
# repro_real_client.sh CLIENT_PY ROUNDS PARALLEL: the instrumented server, then ROUNDS rounds of
# PARALLEL concurrent `CLIENT_PY monitor 0.3` (the test client, 5 PVs); counts clients that
# re-made a channel ("a new channel" on stderr) or failed. Loopback only.
set -u
cd "$(dirname "$0")/../.."
CLIENT=$1; ROUNDS=${2:-30}; PAR=${3:-8}
OUT=${OUT:-/tmp/caroot_real}
source wip/caroot/start_server.sh 5996
NAMES="RFGUN:T_G RFGUN:TICK:TIME RFGUN:T_1 RFGUN:PID:SENSORS RFGUN:SP"
remade=0; failed=0; total=0
for r in $(seq 1 $ROUNDS); do
  pids=()
  for i in $(seq 1 $PAR); do
    nice -n 19 $PY $CLIENT monitor 0.3 $NAMES >$OUT/c_${r}_$i.json 2>$OUT/c_${r}_$i.err &
    pids+=($!)
  done
  for p in "${pids[@]}"; do wait $p || failed=$((failed+1)); done
  for i in $(seq 1 $PAR); do
    total=$((total+1))
    grep -q "a new channel" $OUT/c_${r}_$i.err && remade=$((remade+1))
  done
done
echo "clients: $total, re-made a channel: $remade, failed: $failed"
kill -INT $SRV; sleep 1; kill $SRV 2>/dev/null; kill $REP 2>/dev/null
wait 2>/dev/null
