#!/usr/bin/env bash
# Idempotent setup: a virtual environment in .venv with every pinned
# dependency, then `colcon build` of ros_ws into ros_ws/install. Each part is
# skipped when a stamp of its inputs says it is up to date, so a second run
# with nothing to do takes about a second. Needs no root.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
if [[ -z ${BAG_DYNAMICS_PYTHON:-} && -x "$VENV/bin/python" ]]; then
  PYTHON="$VENV/bin/python"  # a venv made with BAG_DYNAMICS_PYTHON keeps its interpreter on later runs
else
  PYTHON="${BAG_DYNAMICS_PYTHON:-python3.11}"
  command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
fi

log() { printf '[setup] %s\n' "$*"; }
UV_VERSION=0.13.15  # the installer (not a dependency of the project)
# Bytecode is compiled at install time: this machine sets PYTHONDONTWRITEBYTECODE, so without .pyc
# files every process compiles torch's sources again (import torch: 5.3 s of CPU against 1.5 s
# measured here, a node start 8.9 s against 1.9 s). Part of the stamp: a venv without them is redone.
BYTECODE=compiled

# The ros-jazzy-* wheels exist for CPython 3.11 and 3.12 (Ubuntu 24.04's, apt Jazzy's interpreter).
"$PYTHON" - <<'PY' || { echo "[setup] the ros-jazzy-* wheels need CPython 3.11 or 3.12 (set BAG_DYNAMICS_PYTHON)" >&2; exit 1; }
import sys
raise SystemExit(0 if sys.version_info[:2] in ((3, 11), (3, 12)) else 1)
PY

hash_files() { cat "$@" | sha256sum | cut -d' ' -f1; }

venv_stamp="$( { "$PYTHON" --version; echo "uv $UV_VERSION $BYTECODE"; hash_files "$ROOT/requirements.txt" "$ROOT/constraints.txt" \
    "$ROOT/training/pyproject.toml" "$ROOT/scripts/fix_ros_wheel_cmake.py"; } | sha256sum | cut -d' ' -f1)"
if [[ -x "$VENV/bin/python" && "$(cat "$VENV/.setup-stamp" 2>/dev/null)" == "$venv_stamp" ]]; then
  log "virtual environment up to date"
else
  start=$SECONDS
  log "installing pinned dependencies into $VENV"
  minor() { "$1" -c 'import sys; print(sys.version_info[1])' 2>/dev/null; }
  if [[ -x "$VENV/bin/python" && "$(minor "$VENV/bin/python")" != "$(minor "$PYTHON")" ]]; then
    log "the venv's Python differs from $PYTHON: making it again"
    rm -rf "$VENV"
  fi
  [[ -x "$VENV/bin/python" ]] || "$PYTHON" -m venv "$VENV"
  rm -f "$VENV/.setup-stamp"
  pip_args=(--no-input --disable-pip-version-check --quiet)
  # uv installs the pinned set in about a third of pip's time (measured here: 51 s against 160 s); it
  # reads no pip configuration, so it is given pip's find-links (where this machine keeps the CPU
  # build of torch). Without uv (no index reachable for it) pip does the same work.
  if "$VENV/bin/pip" install "${pip_args[@]}" "uv==$UV_VERSION" 2>/dev/null; then
    find_links=()
    for links in ${PIP_FIND_LINKS:-} $("$VENV/bin/pip" config get global.find-links 2>/dev/null || true); do
      find_links+=(--find-links "$links")
    done
    "$VENV/bin/uv" pip install --quiet --compile-bytecode --python "$VENV/bin/python" "${find_links[@]}" \
      -r "$ROOT/requirements.txt" -c "$ROOT/constraints.txt" || { echo "[setup] uv pip install failed" >&2; exit 1; }
  else
    # The index mirrors here list names they do not hold; pip warns per name.
    "$VENV/bin/pip" install "${pip_args[@]}" -r "$ROOT/requirements.txt" -c "$ROOT/constraints.txt" 2>&1 \
      | grep -v "is ignored: it is neither a file nor a directory" || true
    [[ ${PIPESTATUS[0]} -eq 0 ]] || { echo "[setup] pip install failed" >&2; exit 1; }
  fi
  "$VENV/bin/pip" install "${pip_args[@]}" --no-deps --no-build-isolation -e "$ROOT/training" 2>&1 \
    | grep -v "is ignored: it is neither a file nor a directory" || true
  [[ ${PIPESTATUS[0]} -eq 0 ]] || { echo "[setup] installing training/ failed" >&2; exit 1; }
  "$VENV/bin/python" "$ROOT/scripts/fix_ros_wheel_cmake.py"
  echo "$venv_stamp" > "$VENV/.setup-stamp"
  log "virtual environment ready in $((SECONDS - start)) s"
fi

ws="$ROOT/ros_ws"
# The bundles under models/ are installed by the predictor package: they count
# too (only they: replay leaves caches beside the sample bags there).
stamped=(ros_ws/src)
for bundle in "$ROOT"/models/*/bundle; do
  [[ -d "$bundle" ]] && stamped+=("${bundle#"$ROOT"/}")
done
ws_stamp="$( { echo "$venv_stamp"; cd "$ROOT" && find "${stamped[@]}" -type f ! -name '*.pyc' -print0 | sort -z \
    | xargs -0 sha256sum; } | sha256sum | cut -d' ' -f1)"
if [[ -d "$ws/install" && "$(cat "$ws/install/.setup-stamp" 2>/dev/null)" == "$ws_stamp" ]]; then
  log "ros_ws/install up to date"
else
  start=$SECONDS
  log "colcon build of ros_ws"
  rm -f "$ws/install/.setup-stamp" "$ws/install/.clean-build"
  clean=0; [[ -d "$ws/build" || -d "$ws/install" ]] || clean=1  # nothing built before: a build from clean sources
  (
    cd "$ws"
    export VIRTUAL_ENV="$VENV" PATH="$VENV/bin:$PATH"
    export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
    colcon --log-base log build --base-paths src --build-base build --install-base install \
      --event-handlers console_cohesion- summary+ status-
  )
  echo "$ws_stamp" > "$ws/install/.setup-stamp"
  # tests/workspace/test_setup_and_build.py checks this install instead of building the sources again.
  [[ $clean == 1 ]] && echo "$ws_stamp" > "$ws/install/.clean-build"
  log "ros_ws built in $((SECONDS - start)) s"
fi

# Our own sources (the editable training package, the workspace's install) change between runs;
# compileall rewrites only what changed (about a second when nothing did). Files it cannot compile
# are none of ours, and Python compiles them on import as before.
"$VENV/bin/python" -m compileall -q -j 0 "$ROOT/training/bag_dynamics_training" "$ws/install" >/dev/null \
  || log "some files were not compiled to bytecode (they compile on import instead)"
