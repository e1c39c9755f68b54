#!/bin/bash
#SBATCH --job-name=ppmstereo
#SBATCH --ntasks-per-node=1
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --signal=B:USR1@300
# Several nodes, one torchrun per node (srun) meeting at a c10d rendezvous on the first node;
# the train.py arguments verbatim after the script name:
#   sbatch --nodes=2 --gpus-per-node=8 --cpus-per-task=64 --time=24:00:00 \
#       scripts/slurm/train_multinode.sbatch --config configs/train/dr_sceneflow.yaml run.dir=/shared/runs
# run.dir must be on a file system every node mounts. MASTER_PORT (default 29500) is the
# rendezvous port. The stop path is train.sbatch's, with USR1 sent through srun, which forwards
# it to every task (TERM sent to srun would make it kill the tasks at once).
trap 'ppm_warned=1' USR1
trap 'ppm_terminated=1' TERM
set -u
PPM_ARGS=("$@")
. "${PPMSTEREO_ROOT:-${SLURM_SUBMIT_DIR:-$PWD}}/scripts/slurm/stop_and_requeue.sh" || exit 2
ppm_check_repo
PPM_FORWARD="kill -USR1"     # to srun, which passes it on to each node's torchrun
head=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
ppm_launch srun --kill-on-bad-exit=1 torchrun --nnodes "$SLURM_NNODES" --nproc_per_node "$GPUS_PER_NODE" \
    --rdzv_id "$SLURM_JOB_ID" --rdzv_backend c10d --rdzv_endpoint "$head:${MASTER_PORT:-29500}" \
    "${PPM_TORCHRUN_STOP[@]}" "$PPM_REPO/train.py" "$@"
ppm_finish
