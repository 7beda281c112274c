#!/bin/sh
# Prints the path of a working Python 3.12 interpreter: python3.12 on PATH first (pyenv shims
# on PATH only count when they actually run), then a pyenv-installed 3.12. Fails with a clear
# message otherwise: ROS 2 Jazzy's PyPI wheels exist only for Python 3.12.
if command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
    command -v python3.12
    exit 0
fi
if command -v pyenv >/dev/null 2>&1; then
    root=$(pyenv root)
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.[0-9]+)?$' | sort -t. -k3 -n -r); do
        if [ -x "$root/versions/$v/bin/python3.12" ]; then
            echo "$root/versions/$v/bin/python3.12"
            exit 0
        fi
    done
fi
for p in /usr/bin/python3.12 /usr/local/bin/python3.12 "$HOME/.pyenv/versions"/3.12*/bin/python3.12; do
    if [ -x "$p" ] && "$p" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
        echo "$p"
        exit 0
    fi
done
echo "error: panda bench needs Python 3.12 (ROS 2 Jazzy wheels are built for it): no python3.12 on PATH and no pyenv 3.12; install one (e.g. 'pyenv install 3.12') and retry" >&2
exit 1
