# CAN peer tests (tests/tests/can_canopen_peer.rs): python-can (its slcan interface talks to our
# emulated drives' pty) and python canopen (the independent CANopen master and LocalNode slave our
# master and drives are proven against), in the pyenv python3; socat for the pty pair.
if ! python3 -c "import can, canopen, serial" >/dev/null 2>&1; then
    python3 -m pip install -q --disable-pip-version-check --root-user-action=ignore \
        "python-can==4.6.1" "canopen==2.4.1" pyserial >/dev/null
fi
if ! command -v socat >/dev/null 2>&1; then
    if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -o DPkg::Lock::Timeout=300 socat >/dev/null
fi
