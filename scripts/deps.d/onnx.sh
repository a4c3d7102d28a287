# Detection tests (perception/tests/detect_reference.rs, control/tests/detect_cli.rs): ONNX Runtime's
# library in ./.onnxruntime/ (from the pip wheel, scripts/get_onnxruntime.sh) and, for the reference
# decoder scripts/yolo_reference.py, onnxruntime and numpy in the pyenv python3. Sourced by scripts/test.sh.
if ! python3 -c "import numpy" >/dev/null 2>&1; then
    python3 -m pip install -q --disable-pip-version-check --root-user-action=ignore numpy >/dev/null
fi
# The stereo-model fixtures' generator (scripts/make_stereo_fixture.py, checked by perception/tests/stereo_model.rs).
if ! python3 -c "import onnx" >/dev/null 2>&1; then
    python3 -m pip install -q --disable-pip-version-check --root-user-action=ignore onnx >/dev/null
fi
bash scripts/get_onnxruntime.sh
