"""palletrone replay layer."""
