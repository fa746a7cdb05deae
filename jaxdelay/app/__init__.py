"""The application: command line, configs, run directories, commands, reports and figures.

Only this part imports argparse, tomllib and matplotlib; the library below it never does.
"""
