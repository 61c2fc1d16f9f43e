"""Scripted expert demonstrations."""
