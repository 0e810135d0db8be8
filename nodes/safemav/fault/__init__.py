"""Motor-health EKF (thesis 4.7)."""
