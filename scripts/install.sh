#!/usr/bin/env bash
# Install activelo-dist and everything it needs on a fresh Debian machine (CPU).
set -euo pipefail
cd "$(dirname "$0")/.."
# open3d's wheel links against libusb-1.0 (ImportError libusb-1.0.so.0 otherwise).
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 libgomp1 >/dev/null
fi
PIP="python -m pip"
# Take the CPU torch build explicitly first (a looser requirement can pull a multi-GB CUDA build).
# Set ACTIVELO_TORCH_INDEX to a wheel index (e.g. the PyTorch CPU index) where it is reachable.
if [ -n "${ACTIVELO_TORCH_INDEX:-}" ]; then
  $PIP install -q "torch==2.13.0" --index-url "$ACTIVELO_TORCH_INDEX"
else
  $PIP install -q "torch==2.13.0"
fi
$PIP install -q -e ".[dev]"
python -c "import torch, open3d, ray; assert torch.__version__.split('+')[0] == '2.13.0', 'torch ' + torch.__version__ + ' is not the pinned 2.13.0'; print('installed: torch', torch.__version__, '| open3d', open3d.__version__, '| ray', ray.__version__)"
