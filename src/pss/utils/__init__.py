"""Small shared helpers (devices, json, run folders)."""
