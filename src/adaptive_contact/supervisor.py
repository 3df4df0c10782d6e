"""Status codes recorded at every step of a run (0 = nominal)."""

NOMINAL = 0
STATUS_NAMES = {NOMINAL: "in_contact_adapting"}
