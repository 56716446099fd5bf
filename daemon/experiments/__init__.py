"""Experiments that run the control core against a HAL backend and record every signal."""
