# Shared set-up for ops/* scripts: sourced, not run.
# Picks the cargo target directory: $CARGO_TARGET_DIR if set, else /work/target when it exists
# and is writable (a warm cache shared across clones), else ./target.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
if [ -z "${CARGO_TARGET_DIR:-}" ]; then
  if [ -d /work/target ] && [ -w /work/target ]; then
    export CARGO_TARGET_DIR=/work/target
  else
    export CARGO_TARGET_DIR="$ROOT/target"
  fi
fi
BIN="$CARGO_TARGET_DIR/debug/touchdown"
export TOUCHDOWN_PYTHON="$ROOT/.venv/bin/python"

log() { printf '\033[1m[ops]\033[0m %s\n' "$*" >&2; }

# Rust toolchain components the scripts use.
ensure_rust() {
  command -v cargo >/dev/null || { echo "cargo not found: install Rust (rustup) first" >&2; exit 1; }
  if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
    log "adding rustfmt and clippy"
    rustup component add rustfmt clippy
  fi
}

# The Python peers of the tests, pinned, in .venv (idempotent: reinstalls only when the pins change).
ensure_python() {
  local req="$ROOT/tests/peers/requirements.txt" stamp="$ROOT/.venv/.requirements"
  if [ ! -x "$ROOT/.venv/bin/python" ]; then
    log "creating .venv"
    python3 -m venv "$ROOT/.venv"
  fi
  if ! cmp -s "$req" "$stamp"; then
    log "installing Python peers ($(grep -vc '^#' "$req") packages)"
    "$ROOT/.venv/bin/pip" install --disable-pip-version-check -q -r "$req"
    cp "$req" "$stamp"
  fi
}
