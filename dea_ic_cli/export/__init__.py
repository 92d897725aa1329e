"""``dea-ic export``: the controller of a stored design, ready for a real-time target.

An edge of the pipeline (it reads design.h5 and writes files); the core never imports it.

* :mod:`.description` assembles the controller description -- every coefficient of the controller
  and of the self-sensing chain as the emulation runs them -- from the kernel's own parameter
  records (:func:`dea_ic_cli.sim.setup.build_setup`), so that export and emulation cannot disagree;
* :mod:`.ccode` generates the dependency-free C99 controller from that description;
* :mod:`.matfile` writes the same description as MATLAB nested structs;
* :mod:`.control_models` gives the frozen closed loops and the controller as python-control
  ``StateSpace`` objects (optional extra ``dea-ic[control]``);
* :mod:`.step` is the command: stored design -> files, written atomically.
"""
