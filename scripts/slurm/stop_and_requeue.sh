# Sourced by train.sbatch and train_multinode.sbatch: launch the training step in the
# background, forward a stop to it, and decide from the run's status whether to requeue.
# The stop path, the grace and the decision are explained in docs/cluster.md.
#
# Environment (all optional):
#   GPUS_PER_NODE        processes per node, torchrun's --nproc_per_node (default 8)
#   STOP_GRACE_SECONDS   torchrun's --shutdown-timeout: how long the workers have, after the stop,
#                        to reach a step boundary and save last.pt (default 200; keep it below the
#                        --signal warning time minus about 60 s)
#   PPMSTEREO_ROOT       the repository (default: the directory sbatch was called from)

GPUS_PER_NODE="${GPUS_PER_NODE:-8}"
STOP_GRACE_SECONDS="${STOP_GRACE_SECONDS:-200}"
PPM_REPO="${PPMSTEREO_ROOT:-${SLURM_SUBMIT_DIR:-$PWD}}"
if [ -z "${OMP_NUM_THREADS:-}" ]; then  # only if unset: the CPUs of this node per process
    OMP_NUM_THREADS=$(( ${SLURM_CPUS_ON_NODE:-$(nproc)} / GPUS_PER_NODE ))
    export OMP_NUM_THREADS=$(( OMP_NUM_THREADS > 0 ? OMP_NUM_THREADS : 1 ))
fi
# torchrun handles USR1 too (by default only TERM, INT, HUP, QUIT: USR1 would kill it at once),
# forwards it to every worker's process group and gives them the grace before it kills them.
PPM_TORCHRUN_STOP=(--signals-to-handle "SIGTERM,SIGINT,SIGHUP,SIGQUIT,SIGUSR1"
                   --shutdown-timeout "$STOP_GRACE_SECONDS")
ppm_warned="${ppm_warned:-0}" ppm_terminated="${ppm_terminated:-0}" ppm_forwarded=0
ppm_child="" ppm_forwarded_at=0 ppm_start_step=0

# The job's output, kept as its own descriptor: a trap that runs while a command's output is
# redirected (the first status call's > /dev/null) still logs to the job's output.
exec {ppm_log_fd}>&1
ppm_log() { echo "[$(date '+%F %T')] job ${SLURM_JOB_ID:-?}: $*" >&"$ppm_log_fd"; }

# The repository is there and train.py accepts the arguments (a bad one fails the job here).
ppm_check_repo() {
    if [ ! -f "$PPM_REPO/train.py" ]; then
        ppm_log "no train.py in $PPM_REPO: submit from the repository root or set PPMSTEREO_ROOT"
        exit 2
    fi
    ppm_status > /dev/null || { ppm_log "train.py refused the arguments: ${PPM_ARGS[*]}"; exit 2; }
}

# STATE STEP STEPS JOB_ID RESTART of the run the train.py arguments name: train.py --status reads
# the config (torch-free, a fraction of a second; docs/cluster.md) and the run's status.json.
ppm_status() {
    local line s1 s2 s3 s4 s5 path
    line=$(python "$PPM_REPO/train.py" "${PPM_ARGS[@]}" --status) || return 1
    read -r s1 s2 s3 s4 s5 path <<< "$line"  # the path (last) may hold spaces
    echo "$s1 $s2 $s3 $s4 $s5"
}

# Whether this launch's training processes have their stop handlers installed: the status says
# running, written by this job and restart (a stop sent earlier would kill them).
ppm_ready() {
    local state step steps job restart
    read -r state step steps job restart < <(ppm_status)
    [ "$state" = running ] && [ "$job" = "${SLURM_JOB_ID:-}" ] && [ "$restart" = "${SLURM_RESTART_COUNT:-0}" ]
}

# Send the stop to the training step once it can take it ($PPM_FORWARD: how, set by the script).
ppm_forward() {
    if [ -z "$ppm_child" ] || (( ppm_forwarded )) || ! ppm_ready; then return; fi
    ppm_log "forwarding the stop to the training step (grace ${STOP_GRACE_SECONDS} s)"
    $PPM_FORWARD "$ppm_child"
    ppm_forwarded=1 ppm_forwarded_at=$(date +%s)
}

ppm_on_usr1() { ppm_log "time-limit warning (USR1)"; ppm_warned=1; ppm_forward; }
# TERM (scancel, the time limit itself, preemption) reaches every process of the job from
# slurmstepd; it is only noted here, so that the script never requeues after it.
ppm_on_term() { ppm_log "SIGTERM: the job is ending (not requeued by this script)"; ppm_terminated=1; }

# ppm_launch CMD...: run the training step in the background and wait for it; sets ppm_rc.
ppm_launch() {
    local _state _steps _job _restart
    read -r _state ppm_start_step _steps _job _restart < <(ppm_status)
    if (( ppm_terminated )); then  # TERM before the launch: the job is ending, start nothing
        ppm_log "not starting the training step: the job got SIGTERM"
        exit 143
    fi
    ppm_log "starting at step $ppm_start_step (status $_state), restart ${SLURM_RESTART_COUNT:-0}: $*"
    "$@" &
    ppm_child=$!
    ppm_rc=""
    while [ -z "$ppm_rc" ]; do
        if (( ppm_warned )); then  # a stop to forward, or forwarded: poll until the step ends
            ppm_forward  # a warning that came before the processes were ready goes now
            if (( ppm_forwarded )) && (( $(date +%s) - ppm_forwarded_at > STOP_GRACE_SECONDS + 60 )); then
                ppm_log "the training step outlived its grace: killing it"
                kill -KILL "$ppm_child" 2>/dev/null
            fi
            sleep 2 & wait $!
        else
            wait "$ppm_child"  # returns early when a trap runs
        fi
        if ! kill -0 "$ppm_child" 2>/dev/null; then
            wait "$ppm_child"
            ppm_rc=$?
        fi
    done
}

# Decide from the run's status: finished -> exit 0; warned, stopped and advanced -> requeue;
# anything else -> exit non-zero without a requeue (a crash or a run that cannot progress).
ppm_finish() {
    local state step steps job restart
    read -r state step steps job restart < <(ppm_status)
    ppm_log "training step exited with code $ppm_rc; run status: $state at step $step of $steps"
    if [ "$state" = finished ]; then
        exit 0
    fi
    if (( ppm_terminated )); then
        exit 143
    fi
    if (( ppm_warned )) && [ "$state" = stopped ]; then
        if (( step <= ppm_start_step )); then
            ppm_log "no step was saved in this job (started at $ppm_start_step): not requeued"
            exit 3
        fi
        trap - USR1 TERM
        ppm_log "requeueing: the next job resumes from step $step"
        scontrol requeue "$SLURM_JOB_ID" || { ppm_log "scontrol requeue failed"; exit 4; }
        exit 0  # the requeue is the last act: slurmctld ends this script now
    fi
    ppm_log "the run did not stop on the warning or finish: not requeued"
    exit $(( ppm_rc == 0 ? 1 : ppm_rc ))
}

trap ppm_on_usr1 USR1
trap ppm_on_term TERM
