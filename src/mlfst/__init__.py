"""MLF-ST: multi-task drone state identification and trajectory prediction."""

STATES: tuple[str, ...] = ("IDLE-HOVER", "ASCEND", "TURN", "HMSL", "DESCEND")

__version__ = "0.1.0"
