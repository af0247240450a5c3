"""Benchmark suites behind one interface (see base.py)."""

from eval.suites.base import Expert, Observation, RenderConfig, Suite, SuiteProtocol, TaskEnv, get_suite

__all__ = ["Expert", "Observation", "RenderConfig", "Suite", "SuiteProtocol", "TaskEnv", "get_suite"]
