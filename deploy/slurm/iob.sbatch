#!/usr/bin/env bash
# iob on Slurm: one heterogeneous job, the learner (component 0, a GPU) and N actors
# (component 1, one CPU task each), talking gRPC. Requeue-safe: the run folder is fixed
# by IOB_RUN_DIR (shared between the nodes), and a requeued or restarted job runs the same
# learner command, which resumes from the folder's checkpoint (`iob learner --or-resume`).
#
#   export IOB=/shared/iob-0.1.0-linux-x86_64/bin/iob       # from `make dist`
#   export IOB_CONFIG=/shared/configs/my-run.toml            # distributed.transport = "grpc"
#   export IOB_RUN_DIR=/shared/runs/my-run                   # created, or resumed
#   export IOB_TOKEN=$(openssl rand -hex 32)                 # optional shared secret
#   sbatch deploy/slurm/iob.sbatch
#
# The actor count is component 1's --ntasks (keep distributed.actors equal); each actor's
# index is its rank there, and its restart count is Slurm's, so a requeued actor draws new
# episodes. Before the time limit Slurm sends SIGTERM (--signal), and the learner writes a
# final checkpoint; `scontrol requeue JOBID` then continues the run.
#
#SBATCH --job-name=iob
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=iob-%j.log
#SBATCH --signal=B:TERM@180
# --- resources (tests/slurm.rs swaps this block for a one-node cluster's)
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --mem=32G
#SBATCH --gpus-per-task=1
#SBATCH hetjob
#SBATCH --ntasks=4
#SBATCH --cpus-per-task=1
#SBATCH --mem-per-cpu=2G
# --- end of resources
set -euo pipefail

IOB="${IOB:-iob}"
: "${IOB_CONFIG:?set IOB_CONFIG to the run config, a TOML file readable on every node}"
: "${IOB_RUN_DIR:?set IOB_RUN_DIR to the run folder (on a file system shared by the nodes)}"
port="${IOB_PORT:-50051}"

# The learner's host: the address of the first node of component 0 (its NodeAddr, which is
# the node name unless slurm.conf says otherwise).
learner_node="$(scontrol show hostnames "${SLURM_JOB_NODELIST_HET_GROUP_0:-$SLURM_JOB_NODELIST}" | head -n 1)"
learner_host="$(scontrol show node "$learner_node" | sed -n 's/.*NodeAddr=\([^ ]*\).*/\1/p' | head -n 1)"
learner_host="${learner_host:-$learner_node}"
echo "iob: job ${SLURM_JOB_ID} (restart ${SLURM_RESTART_COUNT:-0}): learner on ${learner_host}:${port}, run folder ${IOB_RUN_DIR}"
mkdir -p "$(dirname "$IOB_RUN_DIR")"

srun --het-group=0 --ntasks=1 "$IOB" learner --config "$IOB_CONFIG" --out "$IOB_RUN_DIR" \
  --or-resume --listen "0.0.0.0:${port}" &
learner=$!

srun --het-group=1 bash -c 'exec "$0" actor --config "$1" --learner "$2" \
  --index "$SLURM_PROCID" --incarnation "${SLURM_RESTART_COUNT:-0}" --give-up-after 600' \
  "$IOB" "$IOB_CONFIG" "${learner_host}:${port}" &
actors=$!

# SIGTERM (time limit, scancel --signal=TERM, preemption): pass it on; the learner checkpoints.
trap 'kill -TERM "$learner" "$actors" 2>/dev/null || true' TERM INT
status=0
wait "$learner" || status=$?
# A trapped signal interrupts `wait`: wait for the learner's own exit after its checkpoint.
while kill -0 "$learner" 2>/dev/null; do wait "$learner" || status=$?; done
wait "$actors" || true
echo "iob: learner exited with status ${status}"
exit "$status"
