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

# System tools the tests use (Debian's packages, installed when missing and this is root):
# iproute2's `ip` makes the network namespace of the NatNet multicast test, openssl makes the
# deployment tests' certificates (ops/zenoh/make-certs), systemd's systemd-analyze verifies the
# units of ops/systemd/.
ensure_system() {
  local missing=()
  command -v ip >/dev/null 2>&1 || missing+=(iproute2)
  command -v openssl >/dev/null 2>&1 || missing+=(openssl)
  command -v systemd-analyze >/dev/null 2>&1 || missing+=(systemd)
  if [ "${#missing[@]}" -gt 0 ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    log "installing ${missing[*]} (Debian)"
    apt-get install -y -qq "${missing[@]}" >/dev/null || { apt-get update -qq && apt-get install -y -qq "${missing[@]}" >/dev/null; }
  fi
}

# Rust toolchain components the scripts use.
ensure_rust() {
  command -v cargo >/dev/null || { echo "cargo not found: install Rust (rustup) first" >&2; exit 1; }
  if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
    log "adding rustfmt and clippy"
    rustup component add rustfmt clippy
  fi
}

# The Python peers of the tests and the models/ package's tools, pinned, in .venv (idempotent:
# reinstalls only when the pins change).
ensure_python() {
  local stamp="$ROOT/.venv/.requirements"
  if [ ! -x "$ROOT/.venv/bin/python" ]; then
    log "creating .venv"
    python3 -m venv "$ROOT/.venv"
  fi
  local reqs=("$ROOT/tests/peers/requirements.txt" "$ROOT/models/requirements.txt" "$ROOT/models/requirements-train.txt")
  if ! cat "${reqs[@]}" | cmp -s - "$stamp"; then
    # torch from PyPI is a ~5 GB CUDA build (it runs on CPU): the first install takes minutes and
    # about 6 GB of disk. No pip cache: it would keep a second copy of every wheel.
    log "installing pinned Python packages (first time: torch, several minutes, ~6 GB)"
    log "disk free before: $(df -h --output=avail "$ROOT" | tail -1 | tr -d ' ')"
    "$ROOT/.venv/bin/pip" install --disable-pip-version-check --no-cache-dir -q "${reqs[@]/#/-r}"
    "$ROOT/.venv/bin/pip" install --disable-pip-version-check --no-cache-dir -q --no-deps -e "$ROOT/models"
    cat "${reqs[@]}" > "$stamp"
  fi
}

# ONNX Runtime's shared library for ort's load-dynamic, taken from PyPI's onnxruntime wheel
# (pinned: ort 2.0.0-rc.15 targets ONNX Runtime 1.31) into .tools/onnxruntime/.
ORT_VERSION=1.31.1
ensure_onnxruntime() {
  local dir="$ROOT/.tools/onnxruntime"
  if [ ! -f "$dir/libonnxruntime.so" ] || [ "$(cat "$dir/VERSION" 2>/dev/null)" != "$ORT_VERSION" ]; then
    log "fetching ONNX Runtime $ORT_VERSION (PyPI wheel onnxruntime==$ORT_VERSION)"
    local tmp
    tmp="$(mktemp -d)"
    python3 -m pip download --disable-pip-version-check --no-cache-dir -q --no-deps --only-binary=:all: \
      -d "$tmp" "onnxruntime==$ORT_VERSION"
    mkdir -p "$dir"
    python3 - "$tmp" "$dir" "$ORT_VERSION" <<'PY'
import glob, sys, zipfile
tmp, out, ver = sys.argv[1:]
(wheel,) = glob.glob(f"{tmp}/onnxruntime-{ver}-*.whl")
with zipfile.ZipFile(wheel) as z:
    data = z.read(f"onnxruntime/capi/libonnxruntime.so.{ver}")
with open(f"{out}/libonnxruntime.so", "wb") as f:
    f.write(data)
with open(f"{out}/VERSION", "w") as f:
    f.write(ver)
PY
    rm -rf "$tmp"
  fi
  export ORT_DYLIB_PATH="$dir/libonnxruntime.so"
}
