"""Tools that measure and build the suites' experts (`stp experts`, the DMControl distillation); the experts
themselves live below their suites, in eval/suites/experts/."""
