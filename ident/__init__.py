"""palletrone ident layer."""
