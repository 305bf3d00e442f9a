# sourced by repro_loop.sh and repro_real_client.sh: loopback CA environment on port ${PORT:-$1},
# the CA repeater and the instrumented server (RATE Hz, SRV_NICE) with their logs in $OUT; sets REP, SRV
PY=${PY:-/work/main/.venv/bin/python}
export PYTHONPATH=$PWD EPICS_CA_ADDR_LIST=127.0.0.1 EPICS_CA_AUTO_ADDR_LIST=NO EPICS_CAS_INTF_ADDR_LIST=127.0.0.1
export EPICS_CA_SERVER_PORT=${PORT:-$1} EPICS_CA_REPEATER_PORT=$(( ${PORT:-$1} + 1 ))
mkdir -p "$OUT"; rm -f "$OUT"/*
nice -n 19 $PY -c "from caproto.sync.repeater import run; run(host='127.0.0.1')" >"$OUT/repeater.log" 2>&1 &
REP=$!
nice -n ${SRV_NICE:-19} $PY wip/caroot/repro_server.py "$OUT/server.jsonl" ${RATE:-5} >"$OUT/server.out" 2>&1 &
SRV=$!
sleep 3
