"""The devices a capture reads: trakSTAR units and depth cameras, real (hardware.py) or played back (mock.py)."""
