"""Two-phase flow on the pore network (docs/model.md §R4–R5).

Laws and solves:

* :mod:`.capillary`    Cieplak–Robbins thresholds (burst, touch, overlap), meniscus pressures;
* :mod:`.quasistatic`  the per-pore threshold table and quasi-static invasion percolation;
* :mod:`.pressure`     the pressure solve of the resistor–battery circuit (direct KLU or CG, masks, errors);
* :mod:`.direct`       the sparse direct solve inside jit (klujax) and its kept pattern;
* :mod:`.trapping`     connected components and trapping of defending clusters.

The moving-capacitor dynamics (Primkulov et al. 2019), one concept per module, re-exported
by the public facade :mod:`.interface`:

* :mod:`.fluids` (fluid properties, Ca*), :mod:`.network` (flow network, options),
  :mod:`.tables` (pore tables), :mod:`.state` (flow state, invasion), :mod:`.circuit`
  (circuit assembly and pinning), :mod:`.search` (breakpoint search), :mod:`.record`
  (event log), :mod:`.step` (flow step and chunk), :mod:`.status` (status and error bits);
* :mod:`.driver`  host drivers of a rigid-pack run, single and batched.
"""
