"""Making the plugin manager, and collecting algorithms, rewards and guards from it.

There is no global manager: :func:`make_plugin_manager` builds one, so tests can inject a fake
plugin without installing anything. Entry points of the ``apsim`` group are loaded one by
one; a plugin that fails to import, raises in a hook, or registers a name twice costs a
one-line warning naming it, and everything else stays usable. Set
``APSIM_DISABLE_PLUGIN_AUTOLOAD=1`` to skip entry points altogether.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from importlib.metadata import entry_points

import pluggy

from apsim import __version__
from apsim.envs.guards import GuardRegistry
from apsim.envs.rewards import RewardRegistry
from apsim.plugins import hookspecs
from apsim.policy.registry import AlgorithmRegistry, AlgorithmSpec, check_registration

AUTOLOAD_ENV = "APSIM_DISABLE_PLUGIN_AUTOLOAD"


class PluginManager(pluggy.PluginManager):
    """A pluggy manager for the ``apsim`` project that remembers where each plugin came from
    and the warnings met while loading (:attr:`warnings`, one line each)."""

    def __init__(self) -> None:
        super().__init__(hookspecs.PROJECT_NAME)
        self.add_hookspecs(hookspecs)
        self.warnings: list[str] = []
        self.origins: dict[str, tuple[str, str]] = {}  # plugin name -> (package, version)

    def add_plugin(self, plugin: object, name: str, package: str, version: str) -> None:
        """Register ``plugin`` under ``name``, provided by ``package`` at ``version``."""
        self.register(plugin, name=name)
        self.origins[name] = (package, version)

    def origin(self, plugin: object) -> tuple[str, str]:
        return self.origins.get(self.get_name(plugin) or "", ("unknown", ""))


def make_plugin_manager(plugins: Iterable[object] = (), autoload: bool | None = None) -> PluginManager:
    """A plugin manager holding apsim's built-in plugin, ``plugins`` (as if from package
    ``test``), and, unless disabled, every installed ``apsim`` entry point."""
    from apsim.plugins import builtin

    pm = PluginManager()
    pm.add_plugin(builtin, "apsim", "apsim", __version__)
    for i, plugin in enumerate(plugins):
        name = getattr(plugin, "__name__", f"plugin{i}")
        try:
            pm.add_plugin(plugin, name, "test", "")
        except pluggy.PluginValidationError as err:  # e.g. a hook with the wrong argument names
            pm.warnings.append(f"plugin {name!r} ignored: {_one_line(err)}")
    if autoload is None:
        autoload = os.environ.get(AUTOLOAD_ENV, "") in ("", "0")
    if autoload:
        _load_entry_points(pm)
    _drop_unknown_hooks(pm)
    return pm


def _one_line(err: BaseException) -> str:
    """An exception's message on one line (pluggy's validation errors span several)."""
    return " ".join(str(err).split())


def _drop_unknown_hooks(pm: PluginManager) -> None:
    """``check_pending()``, turning each plugin with a misspelled hook into a warning."""
    while True:
        try:
            pm.check_pending()
            return
        except pluggy.PluginValidationError as err:
            name = pm.get_name(err.plugin) or "?"
            pm.warnings.append(f"plugin {name!r} ignored: {_one_line(err)}")
            pm.unregister(err.plugin)
            pm.origins.pop(name, None)


def _load_entry_points(pm: PluginManager) -> None:
    for ep in entry_points(group=hookspecs.PROJECT_NAME):
        dist = ep.dist
        package = dist.name if dist is not None else ep.value
        version = dist.version if dist is not None else ""
        if pm.has_plugin(ep.name):
            pm.warnings.append(f"plugin {ep.name!r} from {package} ignored: a plugin of that name is already loaded")
            continue
        try:
            plugin = ep.load()
            pm.add_plugin(plugin, ep.name, package, version)
        except Exception as err:  # a broken plugin must not take the others down
            pm.warnings.append(f"plugin {ep.name!r} from {package} failed to load: {type(err).__name__}: {_one_line(err)}")


def _call_each(pm: PluginManager, hook_name: str, make_register) -> None:
    """Call one hook plugin by plugin, so that a plugin that raises only loses its own part."""
    hook = getattr(pm.hook, hook_name)
    for impl in hook.get_hookimpls():  # in registration order
        name = pm.get_name(impl.plugin) or "?"
        try:
            impl.function(register=make_register(impl.plugin, name))
        except Exception as err:
            pm.warnings.append(f"plugin {name!r} failed in {hook_name}: {type(err).__name__}: {_one_line(err)}")


def collect_algorithms(pm: PluginManager) -> AlgorithmRegistry:
    """Every algorithm the plugins register; bad or duplicate registrations become warnings."""
    registry = AlgorithmRegistry()

    def make_register(plugin: object, plugin_name: str):
        package, version = pm.origin(plugin)

        def register(name, factory, config, summary="", kind="learning", requires=()):
            problems = check_registration(name, factory, config, summary, kind, requires)
            if not problems and name in registry:
                problems = [f"algorithm {name!r} is already registered by {registry.get(name).package}"]
            if problems:
                pm.warnings.extend(f"plugin {plugin_name!r}: {p}; ignored" for p in problems)
                return
            registry.add(AlgorithmSpec(name, factory, config, summary, kind, package, version, tuple(requires)))

        return register

    _call_each(pm, "register_algorithms", make_register)
    return registry


def collect_rewards(pm: PluginManager, registry: RewardRegistry | None = None) -> RewardRegistry:
    """Every reward the plugins register (the built-ins come from apsim's own plugin), in a new
    registry (or added to ``registry``). Pass the result to environments and runs.

    Registering the very same function under its name again is a no-op, so collecting
    twice is harmless; another function under a taken name is a warning.
    """
    registry = RewardRegistry() if registry is None else registry

    def make_register(plugin: object, plugin_name: str):
        package, _ = pm.origin(plugin)

        def register(name, fn, summary="", bounds=None):
            if name in registry and registry.get(name) is fn:
                return
            try:
                registry.register(name, fn, summary, package, bounds=bounds)
            except (ValueError, TypeError) as err:
                pm.warnings.append(f"plugin {plugin_name!r}: {err}; ignored")

        return register

    _call_each(pm, "register_rewards", make_register)
    return registry


def collect_guards(pm: PluginManager, registry: GuardRegistry | None = None) -> GuardRegistry:
    """Every guard the plugins register (the built-ins come from apsim's own plugin), in a new
    registry (or added to ``registry``); a bad or duplicate registration is a warning."""
    registry = GuardRegistry() if registry is None else registry

    def make_register(plugin: object, plugin_name: str):
        package, _ = pm.origin(plugin)

        def register(name, factory, config, summary=""):
            if name in registry and registry.spec(name).factory is factory:
                return
            try:
                registry.register(name, factory, config, summary, package)
            except (ValueError, TypeError) as err:
                pm.warnings.append(f"plugin {plugin_name!r}: {err}; ignored")

        return register

    _call_each(pm, "register_guards", make_register)
    return registry


def plugin_versions(pm: PluginManager, algorithms: AlgorithmRegistry | None = None) -> dict[str, str]:
    """Package versions of every loaded plugin, for the run's ``config.json``, and (given the
    registry) of every distribution a registered algorithm ``requires`` ("not installed" when
    it is missing)."""
    versions = {package: version for package, version in pm.origins.values() if package != "test"}
    for spec in algorithms.specs() if algorithms is not None else ():
        for name in spec.requires:
            versions.setdefault(name, _distribution_version(name))
    return versions


def _distribution_version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"
