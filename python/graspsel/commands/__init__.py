"""Subcommands of the `graspsel` command that belong to no larger subpackage."""
