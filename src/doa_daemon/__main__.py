from doa_daemon.cli import main

raise SystemExit(main())
