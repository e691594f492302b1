"""Readers and writers of logs and configuration files."""
