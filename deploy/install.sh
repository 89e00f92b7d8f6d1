#!/usr/bin/env bash
# Install a3cqp and everything it needs into .venv/ at the repository root.
#   deploy/install.sh          the runtime (and the test tools, which are small)
#   deploy/install.sh --test   also the system packages the tests use (headless Chromium,
#                              docker-compose to validate deploy/compose.yaml, iproute2)
# Idempotent: a second run only checks. The Dockerfile runs this same script.
set -euo pipefail
cd "$(dirname "$0")/.."

with_test=0
[ "${1:-}" = "--test" ] && with_test=1

python=${PYTHON:-}
if [ -z "$python" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      python=$candidate; break
    fi
  done
fi
[ -n "$python" ] || { echo "install: Python 3.11 is required" >&2; exit 1; }

if [ ! -x .venv/bin/python ]; then
  echo "install: creating .venv with $python"
  "$python" -m venv .venv
fi
stamp=.venv/.a3cqp-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip setuptools wheel
  # torch==2.13.0 is pinned in pyproject.toml: the CPU build (never an unpinned torch).
  .venv/bin/python -m pip install --quiet -e ".[test,native]"
  touch "$stamp"
fi
# the compiled controller step (native/, module a3cqp_step), against this environment's Pinocchio
native_stamp=.venv/.a3cqp-native-installed
if [ ! -f "$native_stamp" ] || [ -n "$(find native -newer "$native_stamp" -print -quit)" ]; then
  if ! command -v g++ >/dev/null 2>&1 || ! command -v cmake >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      echo "install: installing Debian's g++ and cmake for the compiled controller step"
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        g++ cmake make >/dev/null
    else
      echo "install: the compiled controller step needs g++ and cmake (>= 3.18); install them and retry" >&2
      exit 1
    fi
  fi
  echo "install: building the compiled controller step (native/, about 90 s)"
  .venv/bin/python -m pip install --quiet --no-build-isolation ./native
  touch "$native_stamp"
fi
.venv/bin/python -c "import zenoh, pinocchio, piqp, a3cqp_step, pybullet, torch, torchrl, viser, mcap, cryptography, pylibfranka, pynetft" 2>/dev/null \
  || { echo "install: the environment does not import; remove .venv and retry" >&2; exit 1; }

# franka-sim, a server speaking the FR3's FCI protocol (a3cqp franka-sim, tests/fr3): it pins
# numpy 1.26.4, so it lives in a venv of its own.
fsim=.venv/franka-sim
if [ ! -x "$fsim/bin/run-franka-sim-server" ]; then
  echo "install: creating $fsim (franka-sim 1.1.7)"
  rm -rf "$fsim"
  "$python" -m venv "$fsim"
  "$fsim/bin/python" -m pip install --quiet --upgrade pip
  "$fsim/bin/python" -m pip install --quiet "franka-sim==1.1.7"
fi

if [ "$with_test" = 1 ] && ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "install: installing Debian's chromium for the dashboard browser test"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
      || echo "install: apt-get could not install chromium; the browser test will be skipped" >&2
  else
    echo "install: chromium not found and cannot apt-get it; the browser test will be skipped" >&2
  fi
fi
if [ "$with_test" = 1 ] && ! command -v docker-compose >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "install: installing Debian's docker-compose (and iproute2) for the deployment tests"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      docker-compose iproute2 >/dev/null; } \
      || echo "install: apt-get could not install docker-compose; its tests will be skipped" >&2
  else
    echo "install: docker-compose not found and cannot apt-get it; its tests will be skipped" >&2
  fi
fi
echo "install: ready (.venv)"
