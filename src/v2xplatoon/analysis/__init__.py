"""Value-of-information analysis: conditional mutual information estimators (eq38)."""

from v2xplatoon.analysis.cmi import (
    ESTIMATORS,
    CMIEstimator,
    CMIResult,
    EstimatorBiasWarning,
    conditional_mutual_information,
    gaussian_cmi,
    gaussian_cmi_from_covariance,
    histogram_cmi,
    knn_cmi,
    register_estimator,
    shuffle_baseline,
)

__all__ = [
    "ESTIMATORS",
    "CMIEstimator",
    "CMIResult",
    "EstimatorBiasWarning",
    "conditional_mutual_information",
    "gaussian_cmi",
    "gaussian_cmi_from_covariance",
    "histogram_cmi",
    "knn_cmi",
    "register_estimator",
    "shuffle_baseline",
]
