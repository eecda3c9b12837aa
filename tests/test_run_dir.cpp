// The output directory of `hygipo train` (issue 10 #14): one process at a time holds it.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "hygipo/io.hpp"
#include "hygipo/run_dir.hpp"

namespace {
using namespace hygipo;
using app::RunDirectory;
namespace fs = std::filesystem;

fs::path fresh(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / (name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  return p;
}

TEST(RunDirectory, ASecondClaimOfTheSameDirectoryIsRefused) {
  const fs::path dir = fresh("hygipo_claim");
  RunDirectory first = RunDirectory::claim_new(dir.string());
  // flock(2) locks belong to the open file description: a second claim conflicts even in the
  // same process, exactly as a second `hygipo train` process would.
  try {
    RunDirectory::claim_new(dir.string());
    FAIL() << "second claim accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("another hygipo train"), std::string::npos) << e.what();
  }
  EXPECT_THROW(RunDirectory::claim_existing(dir.string()), InputError);  // nor a --resume
  fs::remove_all(dir);
}

TEST(RunDirectory, AClaimAfterTheFirstRunWroteIsRefusedAsNotEmpty) {
  const fs::path dir = fresh("hygipo_claim_written");
  {
    RunDirectory first = RunDirectory::claim_new(dir.string());
    std::ofstream(dir / "run.json") << "{}";
  }  // released: the lock is gone, the file stays
  try {
    RunDirectory::claim_new(dir.string());
    FAIL() << "claim of a non-empty directory accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("not empty"), std::string::npos) << e.what();
  }
  RunDirectory again = RunDirectory::claim_existing(dir.string());  // --resume may take it
  fs::remove_all(dir);
}

TEST(RunDirectory, AbandonRemovesOnlyWhatTheClaimCreated) {
  const fs::path dir = fresh("hygipo_claim_abandon");
  {
    RunDirectory c = RunDirectory::claim_new(dir.string());
    std::ofstream(dir / "config.json") << "{}";
    c.abandon({"config.json", "run.json"});
  }
  EXPECT_FALSE(fs::exists(dir));
  {  // "DIR/" is the same directory, created by the claim
    RunDirectory c = RunDirectory::claim_new(dir.string() + "/");
    c.abandon({"config.json"});
  }
  EXPECT_FALSE(fs::exists(dir));
  fs::create_directories(dir);  // the user's own empty directory is kept
  {
    RunDirectory c = RunDirectory::claim_new(dir.string());
    c.abandon({"config.json"});
  }
  EXPECT_TRUE(fs::exists(dir));
  fs::remove_all(dir);
}

TEST(AtomicWrite, AFailedWriteNamesThePathAndErrnoAndLeavesNoTmp) {
  const fs::path dir = fresh("hygipo_atomic");
  fs::create_directories(dir / "target_is_a_directory");
  try {
    write_text_file_atomic((dir / "target_is_a_directory").string(), "x");
    FAIL() << "rename over a directory accepted";
  } catch (const OutputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find((dir / "target_is_a_directory").string()), std::string::npos) << m;
    EXPECT_NE(m.find("Is a directory"), std::string::npos) << m;
  }
  EXPECT_FALSE(fs::exists(dir / "target_is_a_directory.tmp"));
  try {
    write_text_file_atomic("/dev/full/x", "x");
    FAIL();
  } catch (const OutputError& e) {
    EXPECT_NE(std::string(e.what()).find("Not a directory"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

}  // namespace
