"""bighand-capture: the BigHand2.2M capture system (trakSTAR + depth camera -> IK-annotated MCAP)."""

__version__ = "0.2.0"
