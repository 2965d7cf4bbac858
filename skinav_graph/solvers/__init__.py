"""Layer 6, the estimators: the registry of solver names (:mod:`.registry`), the error-state EKF + RTS smoother
(:mod:`.ekf`), the factor graphs (:mod:`.graph`: batch, iSAM2, fixed lag), and what wraps every solver alike:
the robust post-fit loop and restart (:mod:`.robust`) and the quality verdict (:mod:`.quality`).
"""
