"""Companion-specification nodesets the cell's OPC UA server imports (vendored with their licences, see README.md).

`PACKML_NODESET`: OPC 30050 PackML 1.01 (2020-10-08), `Opc.Ua.PackML.NodeSet2.xml` of OPCFoundation/UA-Nodeset.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PACKML_NODESET", "PACKML_NODE_IDS", "PACKML_URI"]

_HERE = Path(__file__).resolve().parent
PACKML_NODESET = _HERE / "Opc.Ua.PackML.NodeSet2.xml"
PACKML_NODE_IDS = _HERE / "PackML.NodeIds.csv"
PACKML_URI = "http://opcfoundation.org/UA/PackML/"
