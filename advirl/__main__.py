import sys

from advirl.help_speedup import apply_if_asked

apply_if_asked(sys.argv[1:])

from advirl.app import main  # noqa: E402

main()
