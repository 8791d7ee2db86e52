"""Fitting with optimistix: fur parameters, colour and lighting weights to photos, and
the bend-curve coefficients to the summation curves."""

# --- bend-curve refit (issue 4) ---
# --- photo fitting (issue 6) ---
