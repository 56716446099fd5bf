"""The control core: trajectory, observer, control laws, gain design, metrics (paper sections IV-VII)."""
