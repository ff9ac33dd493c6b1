# Sourced by the setup scripts of Python peers that live in a venv of their own.
#
#   pinned_venv NAME WHAT PKG...
#
# makes $root/.venv-NAME (with $PYTHON, default python3) and installs exactly PKG... there
# with --no-deps: the list is the whole resolution, pinned. Idempotent: the list is the stamp,
# and pip runs again only when it changes. WHAT says what is being installed, for the log.

pinned_venv() {
  local name=$1 what=$2
  shift 2
  local python=${PYTHON:-python3}
  local venv=$root/.venv-$name
  local stamp=$venv/.taco-setup-stamp
  local stamp_text="$name: $*"
  command -v "$python" >/dev/null 2>&1 || { echo "setup-$name: '$python' is not on PATH; install it first" >&2; return 1; }
  if [ ! -x "$venv/bin/python" ]; then
    echo "setup-$name: creating $venv"
    "$python" -m venv "$venv"
  fi
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$stamp_text" ]; then
    echo "setup-$name: .venv-$name is up to date"
  else
    echo "setup-$name: installing $what"
    "$venv/bin/pip" install --disable-pip-version-check --no-deps "$@"
    printf '%s' "$stamp_text" > "$stamp"
  fi
}
