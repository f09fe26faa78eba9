"""Write the manual's parameter and topic tables from the code's own tables (settings.SPECS, topics, node PARAMS).

Run by conf.py at every build, so the tables cannot drift from the code.  The node modules import rclpy;
they are imported with it mocked, for their ``PARAMS`` tuples only.
"""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

from sphinx.ext.autodoc.mock import mock

from heli_lmi_ros import settings, topics

NODES = ("controller", "plant_sim", "synthesis", "reference", "recorder")
#: What the nodes import from ROS 2 (mocked: the manual builds without ROS).
ROS_MODULES = [
    "rclpy",
    "launch",
    "launch_ros",
    "rcl_interfaces",
    "geometry_msgs",
    "nav_msgs",
    "std_msgs",
    "std_srvs",
    "diagnostic_msgs",
    "builtin_interfaces",
]


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def parameters_table() -> str:
    """Return the Markdown table of every parameter: default, allowed values, the nodes that declare it."""
    with mock(ROS_MODULES):
        declared = {n: importlib.import_module(f"heli_lmi_ros.nodes.{n}_node").PARAMS for n in NODES}
    rows = ["| parameter | default | allowed | nodes | meaning |", "|---|---|---|---|---|"]
    for spec in settings.SPECS:
        nodes = ", ".join(n for n in NODES if spec.name in declared[n]) or "heli-lmi only"
        rows.append(
            f"| `{spec.name}` | `{spec.default!r}` | {_cell(spec.range_text())} | {nodes} | {_cell(spec.description)} |"
        )
    return "\n".join(rows) + "\n"


def topics_table() -> str:
    """Return the Markdown table of the topics: type, QoS, whether a run records it."""
    specs = [getattr(topics, n) for n in dir(topics) if isinstance(getattr(topics, n), topics.TopicSpec)]
    rows = ["| topic | type | QoS | recorded |", "|---|---|---|---|"]
    for s in sorted(specs, key=lambda s: (s.is_global, s.relative)):
        qos = f"{'reliable' if s.reliable else 'best effort'}, depth {s.depth}"
        if s.transient_local:
            qos += ", transient local"
        rows.append(f"| `{s.relative}` | {s.msgtype} | {qos} | {'yes' if s in topics.RUN_TOPICS else 'no'} |")
    return "\n".join(rows) + "\n"


def api_page() -> str:
    """Return the API reference page: every layer and module of the package, the nodes last (found, not listed).

    ``__main__`` modules are left out: importing one runs its command.
    """
    import heli_lmi_ros

    found = pkgutil.walk_packages(heli_lmi_ros.__path__, "heli_lmi_ros.")
    names = sorted(m.name for m in found if not m.name.endswith(".__main__"))
    names.sort(key=lambda n: n.startswith("heli_lmi_ros.nodes."))
    lines = [
        "API reference",
        "=============",
        "",
        "The ROS-free cores, then the rclpy adapters (built with rclpy mocked).",
        "",
    ]
    for n in names:
        lines += [n, "-" * len(n), "", f".. automodule:: {n}", "   :members:", ""]
    return "\n".join(lines)


def write(out: Path) -> None:
    """Write ``parameters.md``, ``topics.md`` and ``api.rst`` into ``out`` (only when they change: no rebuild loop)."""
    out.mkdir(exist_ok=True)
    with mock(ROS_MODULES):  # walking the package imports the nodes
        api = api_page()
    for name, text in (("parameters.md", parameters_table()), ("topics.md", topics_table()), ("api.rst", api)):
        path = out / name
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
