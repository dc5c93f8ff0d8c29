#!/usr/bin/env bash
# Run the whole test suite in a virtual environment built from the lock file.
#
#   bash scripts/test.sh [PYTEST ARGS]          .venv/ from requirements/lock.txt (created when missing)
#   bash scripts/test.sh --fresh [PYTEST ARGS]  the same, .venv/ rebuilt from scratch first (what CI does)
#   bash scripts/test.sh --latest [--relock] [PYTEST ARGS]
#                                               .venv-latest/ rebuilt with the newest releases of every
#                                               dependency, to see breakage before users do; with
#                                               --relock a passing run rewrites requirements/lock.txt
#
# Debian's Chromium (browser tests) and PostgreSQL (team label store tests) are installed when missing.
set -euo pipefail
cd "$(dirname "$0")/.."

LOCK=requirements/lock.txt
venv=${CELLKIT_VENV:-.venv}
mode=lock fresh=0 relock=0
while [ $# -gt 0 ]; do
  case "$1" in
    --fresh) fresh=1 ;;
    --latest) mode=latest fresh=1 venv=${CELLKIT_VENV:-.venv-latest} ;;
    --relock) relock=1 ;;
    *) break ;;
  esac
  shift
done
if [ "$relock" = 1 ] && [ "$mode" != latest ]; then
  echo "--relock refreshes the lock from a passing --latest run: use --latest --relock" >&2; exit 2
fi

if [ "$fresh" = 1 ]; then rm -rf "$venv"; fi
if [ ! -x "$venv/bin/python" ]; then
  echo "building the test environment in $venv ($mode)"
  python3 -m venv "$venv"
fi
py="$venv/bin/python"
pip_quiet=(--quiet --disable-pip-version-check)
if [ "$mode" = lock ]; then
  "$py" -m pip install "${pip_quiet[@]}" "$(grep -E '^pip==' "$LOCK")"
  "$py" -m pip install "${pip_quiet[@]}" -c "$LOCK" -e '.[test]'
else
  "$py" -m pip install "${pip_quiet[@]}" --upgrade pip
  "$py" -m pip install "${pip_quiet[@]}" --upgrade --upgrade-strategy eager -e '.[test]'
  "$py" -m pip list --format=freeze | grep -iE '^(pytest|pytest-playwright|playwright|panel|bokeh|numpy|opencv-python-headless)=' \
    | tr '\n' ' ' && echo
fi

# Debian packages the tests use for real: Chromium for the browser tests, a PostgreSQL server for the
# team label store (started by the tests themselves in a temporary folder).
debs=()
[ -x /usr/bin/chromium ] || debs+=(chromium)
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || debs+=(postgresql)
if [ ${#debs[@]} -gt 0 ]; then
  echo "installing Debian's ${debs[*]} for the tests"
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${debs[@]}" >/dev/null
fi

tmp=$(mktemp -d)
export XDG_CACHE_HOME="$tmp/cache" MPLCONFIGDIR="$tmp/mpl" PYVISTA_OFF_SCREEN=true \
       VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow OMP_NUM_THREADS=1
# One worker per core, each test file on one worker (module fixtures such as a rendered cell are
# built once); CELLKIT_TEST_WORKERS=0 runs everything in this process. With extra arguments they go to one
# pytest run as they are. Without, the browser tests (tests/ui) run after the rest, on their own: next to
# the CPU-bound files (calibrations, process pools) their servers and Chromium were starved past their
# waits (two of them timed out in a CI run of 2026-12-24), and a user's wait is what they measure.
workers=(-n "${CELLKIT_TEST_WORKERS:-auto}" --dist loadfile)
if [ $# -gt 0 ] && [ "$*" != "-q" ]; then
  "$py" -m pytest "${workers[@]}" "$@"
else
  rc=0
  "$py" -m pytest "${workers[@]}" --ignore=tests/ui "$@" || rc=$?
  "$py" -m pytest "${workers[@]}" tests/ui "$@" || rc=$((rc ? rc : $?))
  [ "$rc" = 0 ] || { echo "the test suite failed (exit $rc): see the runs above"; exit "$rc"; }
fi

if [ "$relock" = 1 ]; then
  mkdir -p "$(dirname "$LOCK")"
  {
    echo "# Exact versions the whole suite passed with (Linux x86_64, $("$py" -c 'import platform; print("Python", platform.python_version())'))."
    echo "# Used as pip constraints by scripts/test.sh, .ci/run and the README's quick start."
    echo "# Refresh on purpose: bash scripts/test.sh --latest --relock (rewrites this file after a passing run)."
    "$py" -m pip --disable-pip-version-check list --format=freeze | grep -iE '^pip=='
    "$py" -m pip --disable-pip-version-check freeze --exclude-editable | grep -viE '^(pip|cellkit)=='
  } > "$LOCK.new"
  mv "$LOCK.new" "$LOCK"
  echo "wrote $LOCK"
fi
