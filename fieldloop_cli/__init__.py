"""The thin command-line layer over design/, simplant/ and runtime/ (click)."""
