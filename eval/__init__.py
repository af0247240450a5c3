"""Evaluation: suites, experts, demonstrations, frozen embeddings, BC policies, rollouts, reports.

Importing it changes nothing: the environment (headless rendering, offline hubs) is set by
`stp.setup_environment()`, which the `stp` command and `eval.suites.get_suite` call.
"""
