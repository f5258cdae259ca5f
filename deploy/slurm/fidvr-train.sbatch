#!/usr/bin/env bash
# fidvr training inside one Slurm allocation: the coordinator on the first node, one worker per
# node (all its cores; FIDVR_WORKERS_PER_NODE for more), the job spec given as the argument.
# Progress goes to the job's output file; the final policy is fetched; the script exits with
# the training job's status. Requeue-safe: a requeued allocation reuses the state directory, the
# coordinator resumes the job from its checkpoint, and the script watches the same job again.
#
#   sbatch --nodes=8 deploy/slurm/fidvr-train.sbatch configs/train/guided-meta-es-tam.toml
#
# Settings (environment variables, all optional; see deploy/slurm/README.md):
#   FIDVR_BIN               the fidvr binary (default: fidvr on PATH, else target/release/fidvr)
#   FIDVR_STATE_DIR         coordinator state (default: $SLURM_SUBMIT_DIR/fidvr-state/$SLURM_JOB_ID)
#   FIDVR_POLICY_OUT        where the policy goes (default: $FIDVR_STATE_DIR/policy.json)
#   FIDVR_PORT              gRPC port (default 7070); FIDVR_HTTP_PORT health/metrics (default 9090)
#   FIDVR_WORKERS_PER_NODE  worker processes per node (default 1)
#   FIDVR_THREADS           threads per worker (default: the node's CPUs / workers per node)
#   FIDVR_READY_TIMEOUT_S   how long to wait for the coordinator (default 120)
#SBATCH --job-name=fidvr-train
#SBATCH --ntasks-per-node=1
#SBATCH --exclusive
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --signal=B:TERM@120
set -euo pipefail

log() { printf '[fidvr-train %s] %s\n' "$(date -u +%H:%M:%S)" "$*"; }
die() { log "error: $*"; exit 2; }

SPEC=${1:-}
[[ -n "$SPEC" ]] || die "usage: sbatch fidvr-train.sbatch JOB.toml"
[[ -f "$SPEC" ]] || die "job spec $SPEC not found"
[[ -n "${SLURM_JOB_ID:-}" ]] || die "not inside a Slurm allocation (run it with sbatch)"

cd "${SLURM_SUBMIT_DIR:-$PWD}"
if [[ -n "${FIDVR_BIN:-}" ]]; then
    BIN=$FIDVR_BIN
elif command -v fidvr >/dev/null 2>&1; then
    BIN=$(command -v fidvr)
else
    BIN=$PWD/target/release/fidvr
fi
[[ -x "$BIN" ]] || die "no fidvr binary at $BIN (build it with cargo build --release -p cli, or set FIDVR_BIN)"

STATE=${FIDVR_STATE_DIR:-$PWD/fidvr-state/$SLURM_JOB_ID}
POLICY_OUT=${FIDVR_POLICY_OUT:-$STATE/policy.json}
PORT=${FIDVR_PORT:-7070}
HTTP_PORT=${FIDVR_HTTP_PORT:-9090}
PER_NODE=${FIDVR_WORKERS_PER_NODE:-1}
READY_TIMEOUT=${FIDVR_READY_TIMEOUT_S:-120}
NODES=$(scontrol show hostnames "$SLURM_JOB_NODELIST")
HEAD=$(head -n1 <<<"$NODES")
NNODES=$(wc -l <<<"$NODES")
CPUS=${SLURM_CPUS_ON_NODE:-$(nproc)}
THREADS=${FIDVR_THREADS:-$(( CPUS / PER_NODE > 0 ? CPUS / PER_NODE : 1 ))}
URL="http://$HEAD:$PORT"
mkdir -p "$STATE"
log "job $SLURM_JOB_ID (restart ${SLURM_RESTART_COUNT:-0}): coordinator on $HEAD:$PORT, $NNODES node(s) x $PER_NODE worker(s) x $THREADS thread(s), state in $STATE"

# The job API listens beyond loopback, so it gets a token; made once per allocation and kept
# in the state directory, so a requeued run can still watch its job.
TOKEN_FILE=$STATE/job.token
if [[ ! -s "$TOKEN_FILE" ]]; then
    (umask 077; head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$TOKEN_FILE")
fi
export FIDVR_JOB_TOKEN
FIDVR_JOB_TOKEN=$(cat "$TOKEN_FILE")
# The worker API gets a token of its own (a worker must not be able to submit jobs, and no one
# else may register as a worker and read the job or forge results).
WORKER_TOKEN_FILE=$STATE/worker.token
if [[ ! -s "$WORKER_TOKEN_FILE" ]]; then
    (umask 077; head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$WORKER_TOKEN_FILE")
fi
# Off loopback the coordinator refuses tokens without TLS (they would travel in cleartext).
# With FIDVR_TLS_CERT, FIDVR_TLS_KEY and FIDVR_TLS_CA (a site's certificates for the nodes) both
# services use TLS; without them the allocation's own interconnect is trusted, said with
# --allow-insecure and logged.
if [[ -n "${FIDVR_TLS_CERT:-}" ]]; then
    [[ -n "${FIDVR_TLS_KEY:-}" && -n "${FIDVR_TLS_CA:-}" ]] ||
        die "FIDVR_TLS_CERT needs FIDVR_TLS_KEY and FIDVR_TLS_CA"
    TLS_ARGS=(--tls-cert "$FIDVR_TLS_CERT" --tls-key "$FIDVR_TLS_KEY")
    CLIENT_ARGS=(--ca "$FIDVR_TLS_CA")
    URL="https://$HEAD:$PORT"
else
    TLS_ARGS=(--allow-insecure)
    CLIENT_ARGS=()
    log "no FIDVR_TLS_CERT: tokens travel in cleartext on the allocation's network (--allow-insecure)"
fi

PIDS=()
cleanup() {
    # SIGTERM first: the coordinator checkpoints, workers give their leases back.
    for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    for p in "${PIDS[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap cleanup EXIT
trap 'log "SIGTERM (preemption or time limit): checkpointing"; exit 143' TERM

srun --nodes=1 --ntasks=1 --nodelist="$HEAD" --overlap --kill-on-bad-exit=0 \
    "$BIN" coordinator --listen "0.0.0.0:$PORT" --http-listen "0.0.0.0:$HTTP_PORT" \
    --state-dir "$STATE" --job-token-file "$TOKEN_FILE" --worker-token-file "$WORKER_TOKEN_FILE" \
    "${TLS_ARGS[@]}" >>"$STATE/coordinator.log" 2>&1 &
PIDS+=($!)

# Ready means the state is loaded and workers are accepted: ask /readyz, not the clock.
ready() {
    if command -v curl >/dev/null 2>&1; then
        curl -fsS "http://$HEAD:$HTTP_PORT/readyz" >/dev/null 2>&1
    else
        (exec 3<>"/dev/tcp/$HEAD/$HTTP_PORT" && printf 'GET /readyz HTTP/1.0\r\n\r\n' >&3 &&
            head -n1 <&3 | grep -q ' 200 ') 2>/dev/null
    fi
}
for ((waited = 0; ; waited++)); do
    ready && break
    kill -0 "${PIDS[0]}" 2>/dev/null || die "the coordinator exited; see $STATE/coordinator.log"
    (( waited < READY_TIMEOUT * 5 )) || die "the coordinator was not ready after ${READY_TIMEOUT}s"
    sleep 0.2
done
log "coordinator ready"

srun --nodes="$NNODES" --ntasks=$(( NNODES * PER_NODE )) --ntasks-per-node="$PER_NODE" \
    --cpus-per-task="$THREADS" --overlap --kill-on-bad-exit=0 \
    "$BIN" worker --coordinator "$URL" --threads "$THREADS" --token-file "$WORKER_TOKEN_FILE" \
    "${CLIENT_ARGS[@]}" >>"$STATE/workers.log" 2>&1 &
PIDS+=($!)

# A requeued allocation finds its job id and watches the resumed job instead of submitting.
JOB_FILE=$STATE/job-id
if [[ -s "$JOB_FILE" ]]; then
    JOB=$(cat "$JOB_FILE")
    log "resuming job $JOB"
else
    JOB=$("$BIN" submit --coordinator "$URL" "${CLIENT_ARGS[@]}" "$SPEC" | tail -n1)
    echo "$JOB" >"$JOB_FILE"
    log "submitted $SPEC as $JOB"
fi

# In the background, waited on: bash runs the TERM trap (Slurm's warning, 120 s before the
# end) only once a foreground command ends, and `watch` ends only with the job.
set +e
"$BIN" watch --coordinator "$URL" "${CLIENT_ARGS[@]}" "$JOB" &
WATCH=$!
PIDS+=("$WATCH")
wait "$WATCH"
STATUS=$?
set -e
if (( STATUS == 0 )); then
    "$BIN" fetch-policy --coordinator "$URL" "${CLIENT_ARGS[@]}" "$JOB" --out "$POLICY_OUT"
    cp "$STATE/jobs/$JOB/metrics.jsonl" "$(dirname "$POLICY_OUT")/metrics.jsonl" 2>/dev/null || true
    log "policy in $POLICY_OUT"
else
    log "job $JOB did not succeed (watch exit $STATUS)"
fi
exit "$STATUS"
