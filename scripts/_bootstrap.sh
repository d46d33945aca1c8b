# Sourced by scripts/test and the other entry scripts: makes sure the
# checkout's virtual environment exists and holds this project (editable) with
# its test extras. Reinstalls only when pyproject.toml changed.
# Override the location with SKYWEAVE_VENV.
SKYWEAVE_VENV="${SKYWEAVE_VENV:-$PWD/.venv}"
_py="${PYTHON:-python3}"
if [[ ! -x "$SKYWEAVE_VENV/bin/python" ]]; then
    echo "skyweave: creating virtual environment in $SKYWEAVE_VENV" >&2
    "$_py" -m venv "$SKYWEAVE_VENV"
fi
SKYWEAVE_PY="$SKYWEAVE_VENV/bin/python"
_stamp="$SKYWEAVE_VENV/.skyweave-install-stamp"
_want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [[ ! -f "$_stamp" || "$(cat "$_stamp")" != "$_want" ]]; then
    echo "skyweave: installing the project and its test + train extras into $SKYWEAVE_VENV" >&2
    "$SKYWEAVE_PY" -m pip install -q --disable-pip-version-check --upgrade pip
    "$SKYWEAVE_PY" -m pip install -q --disable-pip-version-check -e ".[test,train]"
    echo "$_want" > "$_stamp"
fi
export SKYWEAVE_PY
