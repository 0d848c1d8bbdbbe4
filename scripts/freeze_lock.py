"""Write requirements.lock: the exact versions of every distribution pip installed into the venv.

The ROS wheels also unpack egg-info metadata for their inner Python packages (rclpy, std_msgs, ...); those are not
PyPI distributions, carry no INSTALLER record, and are left out, as is this package itself.
"""

import importlib.metadata as metadata
from pathlib import Path

pins = sorted(
    (d.metadata["Name"], d.version) for d in metadata.distributions()
    if (d.read_text("INSTALLER") or "").strip() == "pip" and d.metadata["Name"] != "selfsup-motion-ros"
)
lines = [f"{name}=={version}" for name, version in pins if name.lower() != "pip"]
Path(__file__).resolve().parents[1].joinpath("requirements.lock").write_text("\n".join(lines) + "\n")
print(f"requirements.lock: {len(lines)} pins")
