"""The generated engine: one symbolic model per robot structure, printed as C and run as the
whole closed loop (the plant, encoder, servo, delay, log and stop rules) a chunk of ticks per call.

- :mod:`~ddrobot.engine.symbolic`: the plant's right-hand side and the servo tick as CasADi SX
  expressions (the kernels' RNEA and CRBA on symbols), and their Jacobians.
- :mod:`~ddrobot.engine.ccode`: an SX function printed as straight-line C99.
- :mod:`~ddrobot.engine.build`: the system C compiler, the build cache, loading.
- :mod:`~ddrobot.engine.loop`: the closed loop in C (``loop.c``) around the generated code.
- :mod:`~ddrobot.engine.substeps`: the RK4 substeps a plant needs, from its eigenvalues.
- :mod:`~ddrobot.engine.linearize`: the plant linearized at its rest from the generated
  Jacobians (``ddrobot analyze``).
"""

__all__: list[str] = []  # the submodules are the interface: import them by name
