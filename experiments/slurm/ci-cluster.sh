#!/usr/bin/env bash
# ci-cluster.sh — start/stop a real single-node SLURM cluster on this machine,
# for end-to-end tests of SLURM job arrays (locally and in CI).
#
# Usage:
#   bash experiments/slurm/ci-cluster.sh up       # install if needed, start munged/slurmctld/slurmd, wait for idle node
#   bash experiments/slurm/ci-cluster.sh down     # stop exactly the daemons `up` started (by PID), remove pid files
#   bash experiments/slurm/ci-cluster.sh status   # sinfo + squeue
#   bash experiments/slurm/ci-cluster.sh env      # print `export SLURM_CONF=...` (eval-able)
#
# Environment:
#   RSEM_SLURM_DIR        state dir (default /tmp/rsem-slurm): slurm.conf, logs, pid files, spool, state
#   RSEM_SLURM_CPUS       CPUs to advertise for the node (default: nproc). Larger than nproc
#                         is allowed (oversubscription, via SlurmdParameters=config_overrides).
#   RSEM_SLURM_UP_TIMEOUT seconds to wait for the node to become idle (default 60)
#   RSEM_SLURM_ETC        1 (default) = also install the config as /etc/slurm/slurm.conf when that
#                         file is absent or was written by this script, so sbatch/squeue work without
#                         SLURM_CONF; 0 = never touch /etc/slurm (callers must export SLURM_CONF).
#
# Exit status: 0 ok; 1 failure; 2 usage; 3 "SLURM packages unavailable" (callers treat 3 as skip).
#
# Accounting is off (no slurmdbd): `sacct` does not work. Use squeue polling, output files,
# and `scontrol show job` (records kept MinJobAge=600 s after a job ends). See lib.sh.
set -euo pipefail

STATE_DIR="${RSEM_SLURM_DIR:-/tmp/rsem-slurm}"
CONF="$STATE_DIR/slurm.conf"
ETC_CONF=/etc/slurm/slurm.conf
MARKER="# written by rsem experiments/slurm/ci-cluster.sh"
UP_TIMEOUT="${RSEM_SLURM_UP_TIMEOUT:-60}"
USE_ETC="${RSEM_SLURM_ETC:-1}"
export DEBIAN_FRONTEND=noninteractive

log() { printf '[ci-cluster] %s\n' "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

# --- pid helpers ------------------------------------------------------------

# pid_alive NAME -> 0 if $STATE_DIR/NAME.pid names a live process whose comm is NAME
pid_alive() {
  local name=$1 f="$STATE_DIR/$1.pid" pid comm
  [[ -s $f ]] || return 1
  pid=$(<"$f")
  [[ $pid =~ ^[0-9]+$ ]] || return 1
  [[ -r /proc/$pid/comm ]] || return 1
  comm=$(<"/proc/$pid/comm")
  [[ $comm == "$name" ]]
}

# stop_pid NAME: TERM, wait up to 10 s, then KILL; removes the pid file.
stop_pid() {
  local name=$1 f="$STATE_DIR/$1.pid" pid i
  [[ -e $f ]] || return 0
  if pid_alive "$name"; then
    pid=$(<"$f")
    log "stopping $name (pid $pid)"
    kill -TERM "$pid" 2>/dev/null || true
    for ((i = 0; i < 100; i++)); do
      pid_alive "$name" || break
      sleep 0.1
    done
    if pid_alive "$name"; then
      log "$name (pid $pid) did not exit after SIGTERM; sending SIGKILL"
      kill -KILL "$pid" 2>/dev/null || true
      for ((i = 0; i < 50; i++)); do
        pid_alive "$name" || break
        sleep 0.1
      done
    fi
    pid_alive "$name" && log "WARNING: $name (pid $pid) still alive"
  else
    log "$name: pid file present but process not running (stale)"
  fi
  rm -f "$f"
}

# cancel_jobs: while our controller is up, cancel every job in it and wait (<= 20 s) for the
# queue to drain, so that slurmd kills the job steps (slurmstepd runs in its own session and
# would survive slurmd being stopped).
cancel_jobs() {
  pid_alive slurmctld || return 0
  local ids i
  ids=$(SLURM_CONF=$CONF squeue -h -o '%A' 2>/dev/null | sort -u | tr '\n' ' ') || true
  [[ -n ${ids// /} ]] || return 0
  log "cancelling jobs still in the queue: $ids"
  # shellcheck disable=SC2086
  SLURM_CONF=$CONF scancel $ids 2>/dev/null || true
  for ((i = 0; i < 40; i++)); do
    [[ -z $(SLURM_CONF=$CONF squeue -h -o '%A' 2>/dev/null) ]] && return 0
    sleep 0.5
  done
  log "WARNING: queue not empty 20 s after scancel"
}

# our_stepds: pids of slurmstepd processes spawned by our slurmd (they hold our slurmd.log open)
our_stepds() {
  local d fd target
  for d in /proc/[0-9]*; do
    [[ $(cat "$d/comm" 2>/dev/null) == slurmstepd ]] || continue
    for fd in "$d"/fd/*; do
      target=$(readlink "$fd" 2>/dev/null) || continue
      if [[ $target == "$STATE_DIR"/* ]]; then
        echo "${d#/proc/}"
        break
      fi
    done
  done
}

# kill_leftover_steps: safety net after slurmd is stopped: kill the session of any of our
# slurmstepd processes (the step and the job's processes it started).
kill_leftover_steps() {
  local stepds sids pids sig i
  stepds=$(our_stepds)
  [[ -n $stepds ]] || return 0
  sids=" $(for p in $stepds; do ps -o sid= -p "$p" 2>/dev/null; done | tr -d ' ' | sort -u | tr '\n' ' ')"
  for sig in TERM KILL; do
    pids=$(ps -eo pid=,sid= | awk -v s="$sids" 'index(s, " " $2 " ") { print $1 }')
    [[ -n $pids ]] || return 0
    log "killing leftover job-step processes (SIG$sig): $(tr '\n' ' ' <<<"$pids")"
    # shellcheck disable=SC2086
    kill -"$sig" $pids 2>/dev/null || true
    for ((i = 0; i < 30; i++)); do
      pids=$(ps -eo pid=,sid= | awk -v s="$sids" 'index(s, " " $2 " ") { print $1 }')
      [[ -n $pids ]] || return 0
      sleep 0.1
    done
  done
}

# start_bg NAME CMD...: run CMD detached (own session), log to $STATE_DIR/NAME.log, record pid.
start_bg() {
  local name=$1; shift
  # stdout/stderr go to NAME.out; the daemon's own log file is NAME.log (slurm.conf)
  (cd "$STATE_DIR" && exec setsid nohup "$@" </dev/null >>"$STATE_DIR/$name.out" 2>&1) &
  local pid=$! i
  echo "$pid" >"$STATE_DIR/$name.pid"
  # wait for setsid/nohup to exec the daemon, so that pid_alive (which checks comm) is meaningful
  for ((i = 0; i < 50; i++)); do
    pid_alive "$name" && break
    [[ -e /proc/$pid ]] || break
    sleep 0.1
  done
  log "started $name (pid $pid)"
}

# --- install ----------------------------------------------------------------

ensure_packages() {
  if command -v slurmctld >/dev/null && command -v slurmd >/dev/null \
     && command -v sbatch >/dev/null && [[ -x /usr/sbin/munged ]]; then
    return 0
  fi
  if ! command -v apt-get >/dev/null; then
    log "SLURM packages unavailable (no apt-get on this machine)"
    exit 3
  fi
  local pkgs=(slurmctld slurmd slurm-client munge)
  local t0=$SECONDS
  log "installing ${pkgs[*]} (apt-get)"
  if ! apt-get install -y -q --no-install-recommends "${pkgs[@]}" >"/tmp/rsem-slurm-apt.log" 2>&1; then
    log "apt-get install failed; running apt-get update and retrying"
    if ! { apt-get update -q && apt-get install -y -q --no-install-recommends "${pkgs[@]}"; } \
         >>"/tmp/rsem-slurm-apt.log" 2>&1; then
      tail -n 20 /tmp/rsem-slurm-apt.log >&2 || true
      log "SLURM packages unavailable (apt-get install ${pkgs[*]} failed; log: /tmp/rsem-slurm-apt.log)"
      exit 3
    fi
  fi
  if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || [[ ! -x /usr/sbin/munged ]]; then
    log "SLURM packages unavailable (installed, but slurmctld/slurmd/munged not found)"
    exit 3
  fi
  log "installed in $((SECONDS - t0)) s: $(dpkg-query -W -f='${Package} ${Version}; ' "${pkgs[@]}" 2>/dev/null)"
}

# --- munge ------------------------------------------------------------------

munge_works() {
  command -v munge >/dev/null && munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1
}

ensure_munge() {
  id munge >/dev/null 2>&1 || die "user 'munge' does not exist (munge package broken?)"
  install -d -o munge -g munge -m 0755 /run/munge
  install -d -o munge -g munge -m 0700 /etc/munge
  install -d -o munge -g munge -m 0700 /var/lib/munge
  install -d -o munge -g munge -m 0700 /var/log/munge
  if [[ ! -s /etc/munge/munge.key ]]; then
    log "creating /etc/munge/munge.key"
    if command -v mungekey >/dev/null; then
      mungekey --create --keyfile=/etc/munge/munge.key --force >/dev/null
    elif command -v create-munge-key >/dev/null; then
      create-munge-key -f >/dev/null
    else
      dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
    fi
  fi
  chown munge:munge /etc/munge/munge.key
  chmod 0400 /etc/munge/munge.key

  if pid_alive munged && munge_works; then
    log "munged already running (ours, pid $(<"$STATE_DIR/munged.pid"))"
    return 0
  fi
  if munge_works; then
    log "munged already running (not started by this script; will not stop it on down)"
    rm -f "$STATE_DIR/munged.pid"
    return 0
  fi
  rm -f /run/munge/munged.pid
  # munged daemonizes itself; take its pid from the pid file it writes.
  runuser -u munge -- /usr/sbin/munged --pid-file=/run/munge/munged.pid \
    >>"$STATE_DIR/munged.log" 2>&1 || { cat "$STATE_DIR/munged.log" >&2; die "munged failed to start"; }
  local i
  for ((i = 0; i < 50; i++)); do
    [[ -s /run/munge/munged.pid ]] && munge_works && break
    sleep 0.1
  done
  [[ -s /run/munge/munged.pid ]] || die "munged wrote no pid file"
  cp /run/munge/munged.pid "$STATE_DIR/munged.pid"
  munge_works || { tail -n 20 /var/log/munge/munged.log >&2 || true; die "munge -n | unmunge fails"; }
  log "started munged (pid $(<"$STATE_DIR/munged.pid"))"
}

# --- slurm.conf -------------------------------------------------------------

write_conf() {
  local host cpus ncpu mem_mb extra=""
  host=$(hostname -s)
  ncpu=$(nproc)
  cpus="${RSEM_SLURM_CPUS:-$ncpu}"
  [[ $cpus =~ ^[1-9][0-9]*$ ]] || die "RSEM_SLURM_CPUS must be a positive integer, got '$cpus'"
  # a bit less than the real memory (MB), so the node is never drained for low memory
  mem_mb=$(awk '/^MemTotal:/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
  if ((cpus > ncpu)); then
    extra="SlurmdParameters=config_overrides"
  fi
  cat >"$CONF" <<EOF
$MARKER
# state dir: $STATE_DIR
ClusterName=rsem-ci
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=6817
SlurmdPort=6818
AuthType=auth/munge
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$STATE_DIR/ctld-state
SlurmdSpoolDir=$STATE_DIR/slurmd-spool
SlurmctldPidFile=$STATE_DIR/slurmctld.daemon.pid
SlurmdPidFile=$STATE_DIR/slurmd.daemon.pid
SlurmctldLogFile=$STATE_DIR/slurmctld.log
SlurmdLogFile=$STATE_DIR/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
MailProg=/bin/true
SwitchType=switch/none
ReturnToService=2
SchedulerType=sched/backfill
SchedulerParameters=bf_interval=2
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
SlurmctldTimeout=30
SlurmdTimeout=30
MessageTimeout=10
InactiveLimit=0
KillWait=5
MinJobAge=600
Waittime=0
MaxArraySize=100001
MaxJobCount=100000
$extra
NodeName=$host NodeAddr=127.0.0.1 NodeHostname=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF
  if [[ $USE_ETC == 1 ]]; then
    if [[ ! -e $ETC_CONF ]] || grep -qxF "$MARKER" "$ETC_CONF" 2>/dev/null; then
      install -d -m 0755 /etc/slurm
      cp "$CONF" "$ETC_CONF.rsem-tmp" && mv -f "$ETC_CONF.rsem-tmp" "$ETC_CONF"
      : >"$STATE_DIR/etc-conf-installed"
    else
      log "NOTE: $ETC_CONF exists and is not ours; left alone. Clients need: export SLURM_CONF=$CONF"
    fi
  fi
}

# --- status checks ----------------------------------------------------------

node_state() {
  SLURM_CONF=$CONF sinfo -h -N -o '%t' 2>/dev/null | head -n 1 || true
}

print_logs() {
  local f
  for f in "$STATE_DIR"/slurmctld.out "$STATE_DIR"/slurmctld.log "$STATE_DIR"/slurmd.out "$STATE_DIR"/slurmd.log \
           "$STATE_DIR"/munged.log /var/log/munge/munged.log; do
    [[ -s $f ]] || continue
    printf '\n===== %s (last 40 lines) =====\n' "$f" >&2
    tail -n 40 "$f" >&2 || true
  done
}

cluster_up() {
  pid_alive slurmctld && pid_alive slurmd && munge_works && [[ -n $(node_state) ]]
}

# --- subcommands ------------------------------------------------------------

cmd_up() {
  local t0 t_start
  t0=$(date +%s.%N)
  if [[ $(id -u) -ne 0 ]]; then
    die "must run as root (installs packages, runs daemons as root)"
  fi
  mkdir -p "$STATE_DIR"
  if [[ -s $CONF ]] && cluster_up; then
    log "cluster already up (slurmctld pid $(<"$STATE_DIR/slurmctld.pid"), slurmd pid $(<"$STATE_DIR/slurmd.pid"), node state $(node_state)); nothing to do"
    print_env
    return 0
  fi
  # a partial/stale previous start: stop what is left of it first
  if [[ -e $STATE_DIR/slurmctld.pid || -e $STATE_DIR/slurmd.pid || -e $STATE_DIR/munged.pid ]]; then
    log "found pid files of a previous (partial) start; stopping it first"
    cmd_down
    mkdir -p "$STATE_DIR"
  fi

  ensure_packages
  t_start=$(date +%s.%N)
  # from here on, a failed start stops whatever it started (so CI never leaks daemons)
  trap 'rc=$?; if ((rc != 0)); then log "start-up failed; stopping what was started"; cmd_down || true; fi' EXIT
  ensure_munge

  # fresh controller state and spool every time: a test cluster starts empty
  rm -rf "$STATE_DIR/ctld-state" "$STATE_DIR/slurmd-spool"
  install -d -m 0755 "$STATE_DIR/ctld-state" "$STATE_DIR/slurmd-spool"
  rm -f "$STATE_DIR"/slurm{ctld,d}.{log,out} "$STATE_DIR"/*.daemon.pid
  write_conf


  local host
  host=$(hostname -s)
  start_bg slurmctld /usr/sbin/slurmctld -D -f "$CONF"
  start_bg slurmd /usr/sbin/slurmd -D -f "$CONF" -N "$host"

  local deadline state=""
  deadline=$((SECONDS + UP_TIMEOUT))
  while ((SECONDS < deadline)); do
    if ! pid_alive slurmctld; then
      print_logs; die "slurmctld exited during start-up (see logs above)"
    fi
    if ! pid_alive slurmd; then
      print_logs; die "slurmd exited during start-up (see logs above)"
    fi
    state=$(node_state)
    case $state in
      idle|mix|alloc) break ;;
      drain*|drng*|inval*|fail*)
        SLURM_CONF=$CONF scontrol show node "$host" >&2 || true
        print_logs; die "node $host is in state '$state'" ;;
    esac
    sleep 0.5
  done
  if [[ $state != idle && $state != mix && $state != alloc ]]; then
    SLURM_CONF=$CONF sinfo >&2 || true
    print_logs
    die "node did not become idle within ${UP_TIMEOUT}s (last state: '${state:-none}')"
  fi
  local t1
  t1=$(date +%s.%N)
  log "cluster up: node $host state=$state, $(SLURM_CONF=$CONF sinfo -h -N -o '%c CPUs, %m MB') partition debug"
  trap - EXIT
  log "start-up took $(awk -v a="$t_start" -v b="$t1" 'BEGIN{printf "%.1f", b-a}') s (daemons), $(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.1f", b-a}') s total incl. install check"
  print_env
}

print_env() {
  if [[ -e $STATE_DIR/etc-conf-installed ]] && grep -qxF "$MARKER" "$ETC_CONF" 2>/dev/null; then
    log "config installed at $ETC_CONF (SLURM_CONF not needed); or: export SLURM_CONF=$CONF"
  else
    log "clients need: export SLURM_CONF=$CONF"
  fi
}

cmd_down() {
  if [[ ! -d $STATE_DIR ]]; then
    log "no state dir $STATE_DIR; nothing to stop"
    return 0
  fi
  # cancel jobs first (so slurmd ends their steps), then slurmd, then the controller, then munged
  cancel_jobs
  stop_pid slurmd
  kill_leftover_steps
  stop_pid slurmctld
  stop_pid munged
  rm -f "$STATE_DIR"/*.daemon.pid
  if [[ -e $STATE_DIR/etc-conf-installed ]]; then
    if grep -qxF "$MARKER" "$ETC_CONF" 2>/dev/null; then
      rm -f "$ETC_CONF"
    fi
    rm -f "$STATE_DIR/etc-conf-installed"
  fi
  log "cluster down (state and logs kept in $STATE_DIR)"
}

cmd_status() {
  if [[ ! -s $CONF ]]; then
    log "not configured ($CONF missing): run '$0 up'"
    return 1
  fi
  local n
  for n in munged slurmctld slurmd; do
    if pid_alive "$n"; then
      log "$n: running (pid $(<"$STATE_DIR/$n.pid"))"
    elif [[ $n == munged ]] && munge_works; then
      log "munged: running (not started by this script)"
    else
      log "$n: not running"
    fi
  done
  export SLURM_CONF=$CONF
  sinfo || return 1
  squeue || return 1
}

case "${1:-}" in
  up) cmd_up ;;
  down) cmd_down ;;
  status) cmd_status ;;
  env) echo "export SLURM_CONF=$CONF" ;;
  *)
    echo "usage: $0 {up|down|status|env}" >&2
    exit 2 ;;
esac
