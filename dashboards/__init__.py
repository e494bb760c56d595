"""palletrone dashboards layer."""
