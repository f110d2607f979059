from mpigen.cli import entry

entry()
