# @package _global_
# The project's recipe: the case files hold its settings; nothing to change here.
