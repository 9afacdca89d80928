#!/usr/bin/env bash
# Install (once) and run the peer implementations of rsem's workload, one JSON line each.
#
#   benches/peers/run_peers.sh [OUT.jsonl]        # default OUT: /tmp/peers.jsonl (truncated)
#   PEERS_QUICK=1 benches/peers/run_peers.sh      # 100 train + 50 test episodes, 16 JAX agents
#
# Environment knobs:
#   PEERS_QUICK=1            quick mode (see above); default: the full paper protocol
#   PEERS_ONLY="a b"         subset of: numpy_reinforce torch_gym jax_vmap env_only check_physics
#                            (default: all but check_physics)
#   PEERS_NUMPY_ARGS, PEERS_TORCH_ARGS, PEERS_JAX_ARGS, PEERS_ENV_ARGS
#                            extra arguments for that peer, e.g. PEERS_JAX_ARGS="--threads 1"
#   PEERS_VENV=DIR           venv location (default benches/peers/.venv)
#   PEERS_PYTHON=python3.11  interpreter that creates the venv
#   PEERS_NO_INSTALL=1       never run pip (use the venv as it is)
#
# Every line in OUT is one JSON object; the throughput lines have
#   peer, mode, agents, train_episodes, test_episodes, train_s, test_s, compile_s, env_steps,
#   masked_steps, steps_per_s, train_s_per_agent, test_s_per_agent, versions, ...
# and env_only's lines have peer "env_only/<env>" with envs, steps, real_steps, steps_per_s.
# A peer that crashes fails the script; a peer whose packages are missing is skipped with a
# "SKIP" message on stderr (and a {"peer": ..., "skipped": reason} line in OUT).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
OUT="${1:-/tmp/peers.jsonl}"
VENV="${PEERS_VENV:-$HERE/.venv}"
# Peers run from $HERE: a relative PEERS_VENV (e.g. benches/peers/.venv) means the caller's directory.
case "$VENV" in /*) ;; *) VENV="$PWD/$VENV" ;; esac
PYTHON="${PEERS_PYTHON:-python3}"
MODE=full
if [[ -n "${PEERS_QUICK:-}" && "${PEERS_QUICK}" != 0 ]]; then MODE=quick; fi
PEERS="${PEERS_ONLY:-numpy_reinforce torch_gym jax_vmap env_only}"

log() { echo "[run_peers] $*" >&2; }

# --- venv + install (idempotent: a stamp holds the hash of the requirement files) ----------
if [[ ! -x "$VENV/bin/python" ]]; then
    log "creating venv $VENV"
    "$PYTHON" -m venv "$VENV"
fi
VPY="$VENV/bin/python"
STAMP="$VENV/.peers-installed"
WANT="$(cat "$HERE/requirements.txt" "$HERE/constraints.txt" | sha256sum | cut -d' ' -f1)"

group_lines() {  # the requirement lines of one "# group: NAME" block
    awk -v g="$1" '/^# group:/ {on = ($3 == g); next} on && NF && $1 !~ /^#/' "$HERE/requirements.txt"
}

if [[ -z "${PEERS_NO_INSTALL:-}" && "$(cat "$STAMP" 2>/dev/null || true)" != "$WANT" ]]; then
    log "installing requirements into $VENV (torch's PyPI wheel brings ~4 GiB of CUDA libs)"
    "$VPY" -m pip install -q --upgrade pip >&2 || log "WARN: could not upgrade pip"
    if "$VPY" -m pip install -q -r "$HERE/requirements.txt" -c "$HERE/constraints.txt" >&2; then
        echo "$WANT" > "$STAMP"
    else
        log "WARN: installing everything at once failed; trying group by group"
        for g in base torch jax; do
            mapfile -t reqs < <(group_lines "$g")
            if ! "$VPY" -m pip install -q "${reqs[@]}" -c "$HERE/constraints.txt" >&2; then
                log "WARN: group '$g' (${reqs[*]}) could not be installed; its peers will be skipped"
            fi
        done
    fi
fi

have() {  # have MODULE...: all importable in the venv
    local m
    for m in "$@"; do "$VPY" -c "import $m" >/dev/null 2>&1 || return 1; done
}

: > "$OUT"
run_peer() {  # run_peer NAME "MODULES" SCRIPT [ARGS...]
    local name="$1" mods="$2" script="$3"
    shift 3
    # shellcheck disable=SC2086
    if ! have $mods; then
        log "SKIP $name: python modules not installed: $mods"
        printf '{"peer": "%s", "mode": "%s", "skipped": "missing python modules: %s"}\n' \
            "$name" "$MODE" "$mods" >> "$OUT"
        return 0
    fi
    log "running $name ($MODE): $script $*"
    local lines
    lines="$(cd "$HERE" && "$VPY" "$script" --mode "$MODE" --json "$@")" || {
        log "FAIL: $name exited with status $?"
        exit 1
    }
    if ! grep -q '^{' <<<"$lines"; then
        log "FAIL: $name printed no JSON line"
        exit 1
    fi
    grep '^{' <<<"$lines" | tee -a "$OUT"
}

# shellcheck disable=SC2086  # the PEERS_*_ARGS are word-split on purpose
for peer in $PEERS; do
    case "$peer" in
        numpy_reinforce) run_peer numpy_reinforce "numpy" numpy_reinforce.py ${PEERS_NUMPY_ARGS:-} ;;
        torch_gym) run_peer torch_gym "torch gymnasium numpy" torch_gym.py ${PEERS_TORCH_ARGS:-} ;;
        jax_vmap) run_peer jax_vmap "jax optax numpy" jax_vmap.py ${PEERS_JAX_ARGS:-} ;;
        env_only) run_peer env_only "gymnasium numpy" env_only.py ${PEERS_ENV_ARGS:-} ;;
        check_physics) run_peer check_physics "jax gymnasium numpy" check_physics.py ;;
        *) log "unknown peer '$peer'"; exit 2 ;;
    esac
done
log "wrote $(grep -c . "$OUT") line(s) to $OUT"
