"""OpenUSD scene export."""
