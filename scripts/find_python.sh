# Sourced by setup.sh and lerobot_check.sh: `find_python NAME` prints an interpreter that
# runs. A pyenv shim runs only the selected versions, so where NAME does not run, take the
# pyenv-installed version of that name; otherwise print NAME as given (its error then says
# what is missing).
find_python() {
  local name=$1 version
  if ! "$name" -c "" 2>/dev/null && command -v pyenv >/dev/null; then
    version=$(pyenv whence "$name" 2>/dev/null | tail -n 1)
    if [ -n "$version" ]; then
      echo "$(pyenv root)/versions/$version/bin/$name"
      return
    fi
  fi
  echo "$name"
}
