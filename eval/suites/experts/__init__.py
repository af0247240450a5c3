"""The suites' experts, below the suite modules that make them (`Suite.make_expert`): the DMControl sampling
planner and its vectorised rewards, the distilled DMControl MLP expert, the kitchen IK waypoint experts.
They import only eval.suites.base (and each other); tools that build or measure experts live above, in eval/experts/."""
