"""mkdocs hooks: the reference pages generated from the code (cbc_cli.docgen) are added to the
site at build time, and the Commands section of the navigation is filled from the Typer app, so
that neither can drift from the code."""

from mkdocs.structure.files import File

from cbc_cli import docgen


def on_config(config):
    names = docgen.command_names()
    for item in config["nav"]:
        if isinstance(item, dict) and "Commands" in item:
            item["Commands"] = [{"Overview": f"{docgen.COMMANDS_DIR}/index.md"}] + [
                {f"cbc {n}": f"{docgen.COMMANDS_DIR}/{docgen.page_slug(n)}.md"} for n in names]
    return config


def on_files(files, config):
    for path, text in docgen.generated_pages().items():
        existing = files.get_file_from_path(path)
        if existing is not None:
            files.remove(existing)
        files.append(File.generated(config, path, content=text))
    return files
