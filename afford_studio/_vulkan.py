"""Choose a Vulkan driver for SAPIEN before it is imported.

A machine with a hardware Vulkan driver (an NVIDIA/AMD/Intel ICD) keeps it. A machine with none gets
the project-local Mesa lavapipe that ``scripts/bootstrap.sh`` unpacks under ``.deps/mesa`` (software
rendering on the CPU). A user's own ``VK_ICD_FILENAMES`` always wins.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
_HW_ICDS = ("nvidia", "radeon", "amd", "intel")


def lavapipe_icd() -> Path | None:
    """The project-local lavapipe ICD json, or None when the bootstrap has not fetched it."""
    root = Path(os.environ.get("AFFORD_STUDIO_MESA_DIR", PROJECT_ROOT / ".deps" / "mesa"))
    icd = root / "lvp_icd.json"
    return icd if icd.is_file() else None


def hardware_icds() -> list[str]:
    found = []
    for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"):
        for f in glob.glob(os.path.join(d, "*.json")):
            if any(k in os.path.basename(f).lower() for k in _HW_ICDS) and (
                os.path.exists("/dev/dri") or os.path.exists("/dev/nvidia0")
            ):
                found.append(f)
    return found


def configure_vulkan() -> str:
    """Set VK_ICD_FILENAMES if needed; returns a one-line description of the choice."""
    if os.environ.get("VK_ICD_FILENAMES"):
        return f"user VK_ICD_FILENAMES={os.environ['VK_ICD_FILENAMES']}"
    hw = hardware_icds()
    if hw:
        return f"hardware Vulkan ({', '.join(os.path.basename(h) for h in hw)})"
    icd = lavapipe_icd()
    if icd is not None:
        os.environ["VK_ICD_FILENAMES"] = str(icd)
        return f"software Vulkan (Mesa lavapipe at {icd.parent})"
    return "no Vulkan driver configured (run `make setup` to fetch Mesa lavapipe)"
