"""Two-phase flow on the pore network (docs/model.md §R4–R5).

* :mod:`.capillary`  Cieplak–Robbins thresholds (burst, touch, overlap), meniscus pressures;
* :mod:`.pressure`   the pressure solve of the resistor–battery circuit (PCG, masks, errors);
* :mod:`.trapping`   connected components and trapping of defending clusters.

The event-driven moving-capacitor dynamics that uses them is the next piece (issue 4).
"""
