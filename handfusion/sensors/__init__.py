"""Estimators for the wearable's sensors: the stretch-sensing glove (:mod:`.glove`) and others."""
