"""BEV encoders (pillars, occupancy), the STPN backbone and motion head, training losses and evaluation metrics."""
