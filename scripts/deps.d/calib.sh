# Calibration tests (tests/tests/calib_*.rs) compare with OpenCV in the same run: python3-opencv
# (Debian's 4.6) and, for the sample stereo images, opencv-doc. Sourced by scripts/test.sh.
if ! /usr/bin/python3 -c "import cv2" >/dev/null 2>&1 || [ ! -d /usr/share/doc/opencv-doc/examples/data ]; then
    if command -v apt-get >/dev/null 2>&1; then
        SUDO=""
        [ "$(id -u)" -eq 0 ] || SUDO="sudo"
        $SUDO apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -o DPkg::Lock::Timeout=300 \
            python3-opencv opencv-doc >/dev/null
    else
        echo "calib.sh: install python3-opencv and opencv-doc (no apt-get here)" >&2
    fi
fi
