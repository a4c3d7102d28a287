# GigE Vision tests (tests/tests/gige_*.rs): aravis's fake GigE Vision camera (arv-fake-gv-camera-0.8,
# package aravis-tools) and its client tools (arv-tool-0.8, arv-camera-test-0.8, package aravis-tools-cli)
# are the independent peers our client and our emulated camera are proven against.
if ! command -v arv-fake-gv-camera-0.8 >/dev/null 2>&1 || ! command -v arv-tool-0.8 >/dev/null 2>&1 \
    || ! command -v arv-camera-test-0.8 >/dev/null 2>&1; then
    if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq aravis-tools aravis-tools-cli >/dev/null
fi
