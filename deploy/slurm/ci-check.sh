#!/usr/bin/env bash
# The Slurm deployment tested for real: installs Slurm from Debian's packages, starts munge,
# slurmctld and slurmd for a single localhost node (no cgroups: proctrack/linuxproc,
# task/none; the node line from `slurmd -C`), runs deploy/slurm/fidvr-train.sbatch on a short
# training job with two workers, and checks that the job succeeded, the policy was fetched and
# the metrics show every iteration. Stops the daemons it started, by PID.
#
# Needs root (to install packages and run the daemons) and a built target/release/fidvr.
# Where the machine cannot run Slurm it says so and exits 0 with SKIPPED; FIDVR_REQUIRE_SLURM=1
# turns a skip into a failure.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD

skip() {
    echo "SKIPPED: Slurm check: $*"
    if [[ "${FIDVR_REQUIRE_SLURM:-0}" == 1 ]]; then exit 1; fi
    exit 0
}

[[ $(id -u) == 0 ]] || skip "needs root to install and run slurmctld/slurmd"
[[ -x target/release/fidvr ]] || { echo "build target/release/fidvr first" >&2; exit 1; }
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq || skip "apt-get update failed"
    apt-get install -y -qq --no-install-recommends slurm-wlm munge curl >/dev/null ||
        skip "cannot install slurm-wlm and munge from Debian's packages"
fi

WORK=$(mktemp -d /tmp/fidvr-slurm.XXXXXX)
CONF=$WORK/etc
mkdir -p "$CONF" "$WORK/spool/ctld" "$WORK/spool/d" "$WORK/log" "$WORK/run/munge" "$WORK/munge"
PIDS=()
stop_daemons() {
    for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    for p in "${PIDS[@]}"; do
        for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
        kill -KILL "$p" 2>/dev/null || true
    done
}
trap stop_daemons EXIT

# munge with its own key, socket and pid file.
dd if=/dev/urandom of="$WORK/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$WORK/munge/munge.key"
SOCKET=$WORK/run/munge/munge.socket.2
munged --force --key-file="$WORK/munge/munge.key" --socket="$SOCKET" \
    --pid-file="$WORK/run/munge/munged.pid" --log-file="$WORK/log/munged.log" --seed-file="$WORK/munge/seed" ||
    skip "munged does not start here"
for _ in $(seq 50); do [[ -s "$WORK/run/munge/munged.pid" ]] && break; sleep 0.1; done
PIDS+=("$(cat "$WORK/run/munge/munged.pid")")

NODE_LINE=$(slurmd -C | head -n1)
NODE=$(sed -E 's/^NodeName=([^ ]+).*/\1/' <<<"$NODE_LINE")
cat >"$CONF/slurm.conf" <<CONFEOF
ClusterName=fidvr-ci
SlurmctldHost=$NODE
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$SOCKET,cred_expire=10
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
KillWait=5
StateSaveLocation=$WORK/spool/ctld
SlurmdSpoolDir=$WORK/spool/d
SlurmctldPidFile=$WORK/run/slurmctld.pid
SlurmdPidFile=$WORK/run/slurmd.pid
SlurmctldLogFile=$WORK/log/slurmctld.log
SlurmdLogFile=$WORK/log/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
$NODE_LINE State=UNKNOWN
PartitionName=ci Nodes=$NODE Default=YES MaxTime=30:00 State=UP OverSubscribe=YES
CONFEOF
export SLURM_CONF=$CONF/slurm.conf
slurmctld -D -f "$SLURM_CONF" >"$WORK/log/slurmctld.out" 2>&1 &
PIDS+=($!)
slurmd -D -f "$SLURM_CONF" >"$WORK/log/slurmd.out" 2>&1 &
PIDS+=($!)
for i in $(seq 100); do
    if sinfo -h -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then break; fi
    if (( i == 100 )); then
        cat "$WORK/log/slurmctld.log" "$WORK/log/slurmd.log" 2>/dev/null | tail -20
        skip "slurmctld/slurmd did not bring the node up here"
    fi
    sleep 0.2
done
sinfo

# A short real job: the smoke spec, two iterations, two one-thread workers.
SPEC=$WORK/job.toml
sed -e 's/^iterations = .*/iterations = 2/' -e 's/^eval_every = .*/eval_every = 2/' configs/smoke.toml >"$SPEC"
OUT=$WORK/out
mkdir -p "$OUT"
set +e
FIDVR_BIN=$ROOT/target/release/fidvr FIDVR_STATE_DIR=$WORK/state FIDVR_POLICY_OUT=$OUT/policy.json \
FIDVR_WORKERS_PER_NODE=2 FIDVR_THREADS=1 FIDVR_PORT=17070 FIDVR_HTTP_PORT=17090 \
    sbatch --wait --chdir="$ROOT" --output="$OUT/slurm-%j.out" --time=20:00 \
    deploy/slurm/fidvr-train.sbatch "$SPEC"
RC=$?
set -e
cat "$OUT"/slurm-*.out
fail() { echo "Slurm check FAILED: $*" >&2; tail -n 30 "$WORK"/state*/*.log >&2 || true; exit 1; }
(( RC == 0 )) || fail "sbatch --wait exited $RC"
[[ -s "$OUT/policy.json" ]] || fail "no policy fetched"
grep -q '"shape"' "$OUT/policy.json" || fail "the policy file is not a policy"
for it in 0 1 2; do
    grep -q "\"iteration\":$it[,}]" "$OUT/metrics.jsonl" || fail "metrics lack iteration $it"
done
grep -q "job job-0001 succeeded at iteration 2/2" "$OUT"/slurm-*.out || fail "the job did not report success"
WORKERS=$(grep -c "worker registered" "$WORK/state/coordinator.log" || true)
(( WORKERS >= 2 )) || fail "expected two workers, the coordinator saw $WORKERS"
echo "Slurm check: job succeeded with $WORKERS workers, policy and metrics for every iteration"

# Requeue: the same job requeued mid-training resumes from its checkpoint and finishes once.
SPEC4=$WORK/job4.toml
sed -e 's/^iterations = .*/iterations = 4/' configs/smoke.toml >"$SPEC4"
OUT4=$WORK/out4
mkdir -p "$OUT4"
JOBID=$(FIDVR_BIN=$ROOT/target/release/fidvr FIDVR_STATE_DIR=$WORK/state4 FIDVR_POLICY_OUT=$OUT4/policy.json \
    FIDVR_WORKERS_PER_NODE=2 FIDVR_THREADS=1 FIDVR_PORT=17071 FIDVR_HTTP_PORT=17091 \
    sbatch --parsable --chdir="$ROOT" --output="$OUT4/slurm.out" --time=20:00 \
    deploy/slurm/fidvr-train.sbatch "$SPEC4")
for i in $(seq 600); do
    grep -qs '"iteration":2,' "$WORK"/state4/jobs/job-0001/metrics.jsonl && break
    (( i < 600 )) || fail "the requeue job never reached iteration 2"
    sleep 0.2
done
scontrol requeue "$JOBID"
# (Slurm holds a requeued job back for cred_expire + 1 s: 120 s by default, 10 s here.)
echo "requeued Slurm job $JOBID after iteration 2"
for i in $(seq 900); do
    STATE_NOW=$(scontrol show job "$JOBID" 2>/dev/null | sed -nE 's/.*JobState=([A-Z_]+).*/\1/p')
    [[ "$STATE_NOW" == COMPLETED ]] && break
    [[ "$STATE_NOW" == FAILED || "$STATE_NOW" == CANCELLED ]] && { cat "$OUT4/slurm.out"; fail "requeued job ended $STATE_NOW"; }
    (( i < 900 )) || { cat "$OUT4/slurm.out"; fail "requeued job did not complete (state $STATE_NOW)"; }
    sleep 0.2
done
cat "$OUT4/slurm.out"
grep -q "resuming job job-0001" "$OUT4/slurm.out" || fail "the requeued run did not resume the job"
grep -q "resuming at iteration" "$WORK/state4/coordinator.log" || fail "the coordinator did not resume from a checkpoint"
[[ -s "$OUT4/policy.json" ]] || fail "no policy after the requeue"
# The top-level iteration of each line (the update's report has an iteration of its own).
ITS=$(sed -E 's/"update":\{[^}]*\}//' "$WORK/state4/jobs/job-0001/metrics.jsonl" |
    grep -o '"iteration":[0-9]*' | cut -d: -f2 | tr '\n' ' ')
[[ "$ITS" == "0 1 2 3 4 " ]] || fail "metrics iterations after the requeue: $ITS"
echo "Slurm check passed: a plain run, and a run requeued after iteration 2 that resumed and finished"
