"""Each service's logic with no Zenoh: the estimator's fusion, the controller's servo,
and the in-process loop that runs them together.
"""
