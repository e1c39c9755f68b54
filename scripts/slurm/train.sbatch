#!/bin/bash
#SBATCH --job-name=ppmstereo
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --signal=B:USR1@300
# One node, torchrun --standalone, the train.py arguments verbatim after the script name:
#   sbatch --gpus-per-node=8 --cpus-per-task=64 --time=24:00:00 scripts/slurm/train.sbatch \
#       --config configs/train/dr_sceneflow.yaml run.dir=/shared/runs
# Submit from the repository root (or set PPMSTEREO_ROOT). GPUs, partition, CPUs, memory and
# time go on the sbatch command line (docs/cluster.md). Five minutes before the time limit the
# batch shell gets USR1, forwards it to torchrun, which forwards it to the workers; they save
# last.pt at the next step boundary and the script requeues the job, which resumes.
trap 'ppm_warned=1' USR1     # first: the warning can come before the library is read
trap 'ppm_terminated=1' TERM
set -u
PPM_ARGS=("$@")
. "${PPMSTEREO_ROOT:-${SLURM_SUBMIT_DIR:-$PWD}}/scripts/slurm/stop_and_requeue.sh" || exit 2
ppm_check_repo
PPM_FORWARD="kill -USR1"     # torchrun is this shell's child: signal it directly
ppm_launch torchrun --standalone --nproc_per_node "$GPUS_PER_NODE" "${PPM_TORCHRUN_STOP[@]}" \
    "$PPM_REPO/train.py" "$@"
ppm_finish
