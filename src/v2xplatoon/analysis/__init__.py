"""Value-of-information analysis: conditional mutual information estimators (eq38)."""
