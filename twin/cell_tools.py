"""The cell's system module: every stationary tool's TCP as a `PERS tooldata`, one module for the task.

A path module names its brush, sponge or spray gun (`t_hard_brush`) and does not declare it: the
controller links the name to this module's PERS when the path module is loaded. A measured
brush radius (the photocell, paper section 9) moves the felt's contact point; the cell writes
the new value into that one PERS through the robot's interface (`tooldata_value`), and every
path on that brush follows it at its next pass without its module being uploaded again.

Each tooldata: robhold FALSE, the tool's contact frame in the robot base (`Cell.T_base_contact`,
so a worn roller's TCP lies on its real circumference), and as `tload` the gripper's load (ABB's
rule for a stationary tool: `twin.loads.gripper_load`).
"""

from __future__ import annotations

from twin.cell import Cell
from twin.loads import gripper_load
from twin.rapid import pose_text, rapid_identifier

__all__ = ["TOOLS_MODULE", "tool_name", "tooldata_value", "tools_module"]

TOOLS_MODULE = "cell_tools"  # the system module's name (and its file: cell_tools.sys)


def tool_name(tool: str) -> str:
    """The RAPID name of a stationary tool's tooldata: `t_hard_brush` for `hard-brush`."""
    return rapid_identifier(f"t_{tool}")


def tooldata_value(cell: Cell, tool: str) -> str:
    """The tool's tooldata as RAPID text, at the cell's calibration now."""
    return f"[FALSE,{pose_text(cell.T_base_contact(tool))},{gripper_load(cell).text()}]"


def tools_module(cell: Cell) -> str:
    """The system module of every tool's PERS tooldata (`MODULE cell_tools(SYSMODULE)`)."""
    lines = [f"MODULE {TOOLS_MODULE}(SYSMODULE)",
             "  ! The cell's stationary tools: each TCP in the robot base (robhold FALSE), tload the gripper's load.",
             "  ! The cell controller writes a brush's value when its radius is measured; path modules use them."]
    for tool in sorted(cell.tools):
        lines.append(f"  PERS tooldata {tool_name(tool)} := {tooldata_value(cell, tool)};")
    lines += ["ENDMODULE", ""]
    return "\n".join(lines)
