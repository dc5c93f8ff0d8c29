#!/usr/bin/env bash
# Install cellkit with its test dependencies (and Debian's Chromium for the browser tests), then run
# the whole test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."

python3 -m pip install --quiet --disable-pip-version-check -e '.[test]'
if [ ! -x /usr/bin/chromium ]; then
  echo "installing Debian's chromium for the browser tests"
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi

tmp=$(mktemp -d)
export XDG_CACHE_HOME="$tmp/cache" MPLCONFIGDIR="$tmp/mpl" PYVISTA_OFF_SCREEN=true \
       VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow OMP_NUM_THREADS=1
python3 -m pytest "$@"
