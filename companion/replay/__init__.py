"""Readers for recorded flight logs (replay tests and ``companion`` analysis commands)."""
