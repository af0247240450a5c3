"""Scripted and planning experts that produce demonstrations."""
