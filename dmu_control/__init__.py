"""dmu-control: clutch engagement design for the powertrain of DMU railcars.

The physics starts from Dižo et al., "Derivation of a simplified mathematical
model of a DMU's powertrain", PRORAIL 2023.  See the README for the modules.
"""

from __future__ import annotations

__version__ = "0.1.0"
