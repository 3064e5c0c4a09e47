"""`trackshift report`: run directories loaded, tabled and drawn."""
