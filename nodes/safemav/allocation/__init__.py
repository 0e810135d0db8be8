"""Control allocation (thesis 4.5.3) and the admissible control-input set (thesis 4.6)."""
