#!/usr/bin/env bash
# CPU PyTorch for the torch interop test and docs/examples/torch_fit.py (optional: the
# test skips without it). Not a test extra: PyPI's Linux wheel pulls the CUDA libraries.
# Tries, in order: torch already importable; a local CPU wheel in pip's find-links
# folder (e.g. /opt/wheels on the build machines); PyTorch's CPU index (one quick try,
# no retries: an offline machine fails fast); else a note.
set -u
PY="${1:?usage: install_torch.sh PYTHON}"
"$PY" -c "import torch" 2>/dev/null && exit 0
for d in ${PIP_FIND_LINKS:-} /opt/wheels; do
    for w in "$d"/torch-*+cpu-*.whl; do
        if [ -f "$w" ] && "$PY" -m pip install -q "$w"; then
            exit 0
        fi
    done
done
if "$PY" -m pip install -q --retries 0 --timeout 15 torch --index-url https://download.pytorch.org/whl/cpu \
        2>/dev/null; then
    exit 0
fi
echo "note: CPU torch could not be installed; the PyTorch interop test will skip"
exit 0
