#!/usr/bin/env bash
# Installs everything crossvs needs on a fresh Debian 12 machine; safe to run again.
#  - system packages: OpenCV (perception), clang/libclang (iceoryx2 and OpenCV bindings),
#    fontconfig/freetype + DejaVu fonts (plot text), g++ (the renderer's OpenH264, built
#    from source);
#  - a Python virtual environment at .venv with ONNX Runtime (its shared library is what the
#    perception process loads), onnx + numpy (test models), pyparrot (the Bebop's interop
#    peer), pymavlink and mavsdk (the MAVLink link's: mavsdk's wheel ships mavsdk_server) and
#    mcap + jsonschema (the independent check of the logs' Foxglove channels);
#  - .cache/env.sh exporting ORT_DYLIB_PATH and CROSSVS_PYTHON for the other scripts.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(libopencv-dev clang libclang-dev g++ pkg-config libfontconfig1-dev libfreetype6-dev fonts-dejavu-core python3-venv)
PIP_PACKAGES=(onnxruntime==1.32.0 onnx numpy pyparrot zeroconf untangle mcap==1.6.0 jsonschema==4.26.0 pymavlink mavsdk)

missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "setup: installing ${missing[*]}"
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c 'import onnxruntime, onnx, numpy, pyparrot, zeroconf, untangle, mcap.reader, jsonschema, pymavlink, mavsdk' 2>/dev/null; then
    echo "setup: creating .venv (${PIP_PACKAGES[*]})"
    python3 -m venv .venv
    .venv/bin/pip install -q --disable-pip-version-check "${PIP_PACKAGES[@]}"
fi

ort_lib=$(.venv/bin/python - <<'PY'
import glob, os, onnxruntime
libs = sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so.*")))
print(libs[-1] if libs else "")
PY
)
[ -n "$ort_lib" ] || { echo "setup: the onnxruntime wheel has no libonnxruntime.so" >&2; exit 1; }
mkdir -p .cache
cat > .cache/env.sh <<ENV
export ORT_DYLIB_PATH="$ort_lib"
export CROSSVS_PYTHON="$PWD/.venv/bin/python"
ENV
echo "setup: ok (ORT_DYLIB_PATH=$ort_lib)"
