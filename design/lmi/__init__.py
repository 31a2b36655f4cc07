"""LMI synthesis (cvxpy): decentralized, observer-based and overlapping designs."""
