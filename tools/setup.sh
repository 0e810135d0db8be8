#!/usr/bin/env bash
# safemav set-up from the project's own files. Idempotent: a second run with nothing changed takes
# seconds. Each step says what it does; a failure names the step and why, and the log to read.
#
#   tools/setup.sh            # everything
#   SAFEMAV_PYTHON=/path/to/python3.11 tools/setup.sh
set -eo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMPS="$VENV/.safemav-stamps"
LOGDIR="$ROOT/.cache/setup"
mkdir -p "$LOGDIR"

step=""
log=""
fail() {
  echo "safemav setup: step '$step' failed: $1" >&2
  if [ -n "$log" ] && [ -f "$log" ]; then
    echo "---- last lines of $log ----" >&2
    tail -n 25 "$log" >&2
  fi
  exit 1
}
trap 'fail "command exited with status $? (line $LINENO)"' ERR
say() { [ -n "${SAFEMAV_QUIET:-}" ] || echo "safemav setup: $*"; }
hash_of() { cat "$@" 2>/dev/null | sha256sum | cut -c1-16; }
stamp_ok() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp_set() { mkdir -p "$STAMPS"; echo "$2" > "$STAMPS/$1"; }

# ---------------------------------------------------------------- 1. tools of the machine
step="system tools"
need=()
command -v cmake >/dev/null 2>&1 || need+=(cmake)
command -v g++ >/dev/null 2>&1 || need+=(g++)
command -v gcc >/dev/null 2>&1 || need+=(gcc)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    log="$LOGDIR/apt.log"
    say "installing ${need[*]} from Debian packages"
    { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y "${need[@]}"; } >"$log" 2>&1 \
      || fail "could not install ${need[*]} with apt-get"
  else
    fail "missing ${need[*]}: install them (e.g. apt-get install ${need[*]}) and run again"
  fi
fi

# ---------------------------------------------------------------- 2. Python 3.11 and the venv
step="python"
PY="${SAFEMAV_PYTHON:-}"
if [ -z "$PY" ]; then
  for c in python3.11 /usr/bin/python3.11 python3; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      PY="$(command -v "$c")"; break
    fi
  done
fi
[ -n "$PY" ] || fail "the ROS 2 Jazzy wheels need CPython 3.11; none found (set SAFEMAV_PYTHON)"

step="virtual environment"
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV with $PY"
  log="$LOGDIR/venv.log"
  "$PY" -m venv "$VENV" >"$log" 2>&1 || fail "python -m venv failed (Debian: apt-get install python3.11-venv)"
fi

# ---------------------------------------------------------------- 3. pinned dependencies
step="pip install (tools/requirements.txt)"
h=$(hash_of "$ROOT/tools/requirements.txt")
if ! stamp_ok requirements "$h"; then
  say "installing pinned dependencies (ROS 2 Jazzy wheels, solvers, links); first time takes a few minutes"
  log="$LOGDIR/pip.log"
  "$VENV/bin/python" -m pip install --disable-pip-version-check -q -r "$ROOT/tools/requirements.txt" >"$log" 2>&1 \
    || fail "pip could not install the pinned requirements"
  stamp_set requirements "$h"
  rm -f "$STAMPS/patch"
fi

# ---------------------------------------------------------------- 4. wheel cmake path fix
# The wheels' *_rosidl_generator_pyExport.cmake files hard-code the wheel builder's Python and numpy
# include paths; rewrite them to this interpreter's.
step="patch ROS wheel cmake exports"
PYINC=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['include'])")
NPINC=$("$VENV/bin/python" -c "import numpy; print(numpy.get_include())")
h=$(echo "$PYINC $NPINC $(stat -c %Y "$VENV/share" 2>/dev/null)" | sha256sum | cut -c1-16)
if ! stamp_ok patch "$h"; then
  files=$(grep -rl "/opt/python/cp311-cp311" "$VENV/share" --include='*.cmake' 2>/dev/null || true)
  for f in $files; do
    sed -i "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NPINC#g; s#/opt/python/cp311-cp311/include/python3.11#$PYINC#g" "$f"
  done
  left=$(grep -rl "/opt/python/cp311-cp311" "$VENV/share" --include='*.cmake' 2>/dev/null | head -1 || true)
  [ -z "$left" ] || fail "a wheel cmake file still names /opt/python: $left"
  say "patched $(echo "$files" | grep -c . || true) cmake export files"
  stamp_set patch "$h"
fi

# ---------------------------------------------------------------- 5. interfaces (colcon, rosidl)
# Two interface packages: safemav_interfaces (interfaces/ itself) and px4_msgs (interfaces/px4_msgs/,
# PX4's messages for the uXRCE-DDS link, nodes/safemav/px4_dds). colcon stops descending at
# interfaces/package.xml, so px4_msgs has its own entry in ros_ws/src (a symlink like the others,
# made here if a checkout lacks it) instead of moving safemav_interfaces down a level: the move would
# change every path that names interfaces/ (this script, README, tests) for no gain, the link is one
# entry, and a plain `colcon build` in ros_ws/ on a robot still finds both packages. Each package has
# its own stamp (hash of its files): a new PX4 message set rebuilds px4_msgs only.
step="colcon build of interfaces/ in ros_ws/"
INSTALL="$ROOT/ros_ws/install"
build_interfaces() {   # package name
  log="$LOGDIR/colcon-$1.log"
  (
    cd "$ROOT/ros_ws"
    export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH"
    rm -rf "build/$1"
    "$VENV/bin/colcon" --log-base log build --merge-install --packages-select "$1" \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF
  ) >"$log" 2>&1 || fail "colcon could not build $1"
}
h=$(cd "$ROOT" && hash_of interfaces/package.xml interfaces/CMakeLists.txt interfaces/msg/* interfaces/srv/*; echo "$VENV")
if ! stamp_ok interfaces "$h" || [ ! -d "$INSTALL/lib/python3.11/site-packages/safemav_interfaces" ]; then
  say "building the interface package safemav_interfaces (colcon + rosidl, ~20 s)"
  build_interfaces safemav_interfaces
  stamp_set interfaces "$h"
fi
step="colcon build of interfaces/px4_msgs/ in ros_ws/"
[ -e "$ROOT/ros_ws/src/px4_msgs" ] || ln -sfn ../../interfaces/px4_msgs "$ROOT/ros_ws/src/px4_msgs"
h=$(cd "$ROOT" && { hash_of interfaces/px4_msgs/package.xml interfaces/px4_msgs/CMakeLists.txt interfaces/px4_msgs/msg/*;
                    ls interfaces/px4_msgs/msg; echo "$VENV"; } | sha256sum | cut -c1-16)
if ! stamp_ok px4_msgs "$h" || [ ! -d "$INSTALL/lib/python3.11/site-packages/px4_msgs" ]; then
  say "building the interface package px4_msgs (colcon + rosidl, ~30 s)"
  build_interfaces px4_msgs
  stamp_set px4_msgs "$h"
fi

# Make the built interfaces importable from the venv: a .pth for Python, the shared libraries in the
# venv's lib/ (the wheels' bootstrap puts that directory on LD_LIBRARY_PATH).
step="link interfaces into the venv"
SITE=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
echo "$INSTALL/lib/python3.11/site-packages" > "$SITE/safemav_ros_ws.pth"
for so in "$INSTALL"/lib/lib*.so; do ln -sfn "$so" "$VENV/lib/$(basename "$so")"; done

# ---------------------------------------------------------------- 6. the project's packages
step="pip install -e nodes bridge tools"
pkgs=()
for d in nodes bridge tools; do [ -f "$ROOT/$d/setup.py" ] && pkgs+=(-e "$ROOT/$d"); done
h=$(cd "$ROOT" && hash_of nodes/setup.py bridge/setup.py tools/setup.py nodes/setup.cfg bridge/setup.cfg)
if ! stamp_ok packages "$h"; then
  say "installing the project's packages in editable mode"
  log="$LOGDIR/pip-editable.log"
  "$VENV/bin/python" -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation "${pkgs[@]}" >"$log" 2>&1 \
    || fail "pip could not install the project's packages"
  stamp_set packages "$h"
fi

# ---------------------------------------------------------------- 7. fast QP backend for the NMPC
# An AVX2 build of HPIPM/BLASFEO (~2x faster NMPC than CasADi's generic one) from a pinned PyPI wheel,
# installed into a private directory because that wheel vendors its own casadi (safemav.nmpc.backend).
step="NMPC fast QP backend"
if [ -z "${SAFEMAV_NO_FAST_QP:-}" ] && grep -q -w avx2 /proc/cpuinfo 2>/dev/null && grep -q -w fma /proc/cpuinfo 2>/dev/null; then
  h=$(grep -o 'FAST_PACKAGE = .*' "$ROOT/nodes/safemav/nmpc/backend.py" | sha256sum | cut -c1-16)
  if ! stamp_ok hpipm "$h"; then
    say "installing the AVX2 HPIPM/BLASFEO build for the NMPC (private directory)"
    log="$LOGDIR/hpipm.log"
    "$VENV/bin/python" -m safemav.nmpc.backend install >"$log" 2>&1 \
      || fail "could not install the NMPC's fast QP backend (SAFEMAV_NO_FAST_QP=1 skips it: the NMPC then uses CasADi's slower build)"
    stamp_set hpipm "$h"
  fi
fi

# ---------------------------------------------------------------- 8. ground-link keys
# The Zenoh bridge is secure by default (mutual TLS + user/password + ACL): make this machine's
# certificates and credentials once (never committed; `safemav gcs keys --force` renews them).
step="bridge keys"
KEYS="${SAFEMAV_BRIDGE_KEYS:-$ROOT/.cache/safemav/bridge}"
if [ -f "$ROOT/bridge/setup.py" ] && [ ! -f "$KEYS/secrets.json" ]; then
  log="$LOGDIR/keys.log"
  say "creating ground-link certificates and credentials in $KEYS"
  "$VENV/bin/safemav" gcs keys --dir "$KEYS" >"$log" 2>&1 || fail "could not create the bridge keys"
fi

# ---------------------------------------------------------------- 9. check
step="import check"
log="$LOGDIR/check.log"
"$VENV/bin/python" -c "import rclpy, safemav, safemav_interfaces.msg, px4_msgs.msg, safemav_tools" >"$log" 2>&1 \
  || fail "the environment does not import (rclpy, safemav, safemav_interfaces, px4_msgs, safemav_tools)"
say "ready ($VENV)"
