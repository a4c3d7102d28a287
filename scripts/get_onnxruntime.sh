#!/usr/bin/env bash
# Puts ONNX Runtime's shared library where the harvester finds it: ./.onnxruntime/libonnxruntime.so
# (git-ignored), copied out of the pip wheel `onnxruntime`, which carries it. perception::detect loads
# it at run time (ort with load-dynamic); ORT_DYLIB_PATH or a configured path overrides the folder.
#
#     bash scripts/get_onnxruntime.sh            # the CPU wheel
#     ORT_WHEEL=onnxruntime-gpu bash scripts/get_onnxruntime.sh   # CUDA / TensorRT providers
#
# Idempotent and quiet: does nothing when the library of the pinned version is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
WHEEL="${ORT_WHEEL:-onnxruntime}"
VERSION="${ORT_VERSION:-1.32.0}"
PY="${PYTHON:-python3}"
DEST=.onnxruntime

if [ -f "$DEST/libonnxruntime.so" ] && [ "$(cat "$DEST/VERSION" 2>/dev/null)" = "$WHEEL $VERSION" ]; then
    exit 0
fi
capi() {
    "$PY" -c 'import os, onnxruntime; print(os.path.join(os.path.dirname(onnxruntime.__file__), "capi"))' 2>/dev/null
}
if ! "$PY" -c "import onnxruntime, sys; sys.exit(onnxruntime.__version__ != '$VERSION')" >/dev/null 2>&1; then
    "$PY" -m pip install -q --disable-pip-version-check --root-user-action=ignore "$WHEEL==$VERSION" >/dev/null
fi
DIR="$(capi)"
LIB="$(ls "$DIR"/libonnxruntime.so* 2>/dev/null | head -n 1 || true)"
if [ -z "$LIB" ]; then
    echo "get_onnxruntime.sh: no libonnxruntime.so in the $WHEEL wheel ($DIR)" >&2
    exit 1
fi
mkdir -p "$DEST"
cp -f "$LIB" "$DEST/libonnxruntime.so"
# The GPU providers are separate libraries that ONNX Runtime opens from its own folder.
for p in "$DIR"/libonnxruntime_providers_*.so; do
    [ -e "$p" ] && cp -f "$p" "$DEST/"
done
echo "$WHEEL $VERSION" > "$DEST/VERSION"
