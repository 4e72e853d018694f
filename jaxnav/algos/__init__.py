"""Learners and planners, each ``make_train(config) -> train(key)`` (PureJaxRL style)."""
