from cosim.cli.main import main

raise SystemExit(main())
