"""The ``sitl-bridge`` process: the fleet's world (``core``), its clocks (``realtime``,
``lockstep``), UDP endpoints (``endpoints``), ground truth (``truth``) and the run (``runner``)."""
