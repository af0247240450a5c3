"""The shipped configs: installed as the package `stp.configs` (pyproject.toml), read by stp.config.config_root."""
