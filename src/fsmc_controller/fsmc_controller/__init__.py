"""Fractional operators, the FSMC + PD control law and GA tuning (pure), plus the controller node."""
